"""Fitting the built-in laws (:mod:`fcopt.fit.laws`) to steady-state logs: weights, outliers and
robust loss, the checks a fit must pass before it goes into a ``fitted.toml`` fragment."""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fcopt.errors import DataFileError, InputError, SolverError
from fcopt.fit.core import FitResult, curve_fit
from fcopt.fit.report import studentized_text
from fcopt.fit.result import MAX_SUMMARY_OUTLIERS
from fcopt.fit.logs import Log
from fcopt.problem import Problem, parse_override, with_values
from fcopt.fit.parameters import FittedParameter, propagate, schema_field, schema_unit, excludes_zero
from fcopt.fit.laws import (ALPHA_KEY, CURRENT_PER_VOLT_KEY, DEFAULT_METER_MAX_FLOW_M3_PER_H, MAGNETIZING_CURRENT_KEY, Law,
                            get_law, laws_for)


@dataclass(frozen=True, eq=False)
class LawFit:
    """A law fitted to logs, with its parameters mapped to problem keys.

    Attributes
    ----------
    law : the law.
    result : the least-squares result (fit parameters as the law names them).
    logs : the logs fitted.
    data : log column -> values (inputs, optional inputs and the output) of the rows used.
    constants : per-row constants the law took from the problem or options.
    parameters : fitted problem-file keys (``fitted.toml``).
    extra : fitted or derived quantities without a problem key.
    held : problem keys (or law parameters) held, with their values.
    notes : what the user must know (identifiability, held parameters, bounds).
    rows : file row number of each data point (the order of ``data``).
    row_log : index into ``logs`` of each data point.
    warnings : findings that make the numbers doubtful (outlier rows), one line each.
    """

    law: Law
    result: FitResult
    logs: tuple[Log, ...]
    data: Mapping[str, np.ndarray]
    constants: Mapping[str, np.ndarray]
    parameters: tuple[FittedParameter, ...]
    extra: tuple[FittedParameter, ...]
    held: Mapping[str, float]
    notes: tuple[str, ...]
    _model: ca.Function = field(repr=False)
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)
    row_log: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)
    warnings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The law's name."""
        return self.law.name

    def predict(self, columns: Mapping[str, Sequence[float]], constants: Mapping[str, float] | None = None
                ) -> np.ndarray:
        """The fitted law at new inputs (for plots), constants default to the first row's."""
        n = len(np.atleast_1d(columns[self.law.inputs[0]]))
        cols = self._columns(columns, constants, n)
        p = np.array([self.result.values[name] for name in self.law.parameter_names])
        return np.array(self._model.map(n)(cols.T, p)).ravel()

    def _columns(self, columns, constants, n) -> np.ndarray:
        out = []
        for name in _x_names(self.law):
            if name in columns:
                out.append(np.broadcast_to(np.asarray(columns[name], dtype=float), (n,)))
            elif name in self.law.optional_inputs:
                out.append(np.full(n, self.law.optional_inputs[name]))
            else:
                value = (constants or {}).get(name, self.constants[name][0])
                out.append(np.full(n, float(value)))
        return np.column_stack(out)

    def outlier_rows(self, limit: int | None = None) -> list[dict]:
        """The data points the outlier test flags, largest studentised residual first.

        Each entry: ``log`` (path), ``row`` (file row number), ``value`` (logged output),
        ``fit`` (the law there), ``residual`` (fit - value), ``studentized`` (external).
        ``limit`` keeps the first ones only.
        """
        st = self.result.studentized
        out = []
        for i in st.outliers[:limit]:
            value = float(self.data[self.law.output][i])
            fit = float(self.result.best_fit[i])
            log = self.logs[int(self.row_log[i])] if self.row_log.size else None
            out.append({"log": str(log.path) if log is not None else None,
                        "row": int(self.rows[i]) if self.rows.size else None, "value": value, "fit": fit,
                        "residual": fit - value, "studentized": float(st.external[i])})
        return out

    def _label(self, i: int) -> str:
        """Data point i as the file and row it came from, with the logged value."""
        where = (f"{self.logs[int(self.row_log[i])].path}: row {int(self.rows[i])}" if self.rows.size
                 else f"point {i}")
        return f"{where} ({self.law.output} {self.data[self.law.output][i]:.6g})"

    def summary(self) -> dict:
        """JSON-safe summary of this law's fit."""
        return {"law": self.law.name, "title": self.law.title, "logs": [str(log.path) for log in self.logs],
                "parameters": {p.name: p.to_dict() for p in self.parameters},
                "extra": {p.name: p.to_dict() for p in self.extra}, "held": dict(self.held),
                "notes": list(self.notes), "warnings": list(self.warnings),
                "outlier_rows": self.outlier_rows(MAX_SUMMARY_OUTLIERS), "result": self.result.summary()}

    def report(self, *, truth: Mapping[str, float] | None = None) -> str:
        """Readable report: the law, what was held, the fit report, outliers and the notes.

        ``truth`` (problem key -> true value, e.g. a synthetic log's ``truth``) prints the
        true values beside the fitted ones.
        """
        truth = dict(truth or {})
        lines = [f"== {self.law.title} [{self.law.name}] ==",
                 f"logs: {', '.join(str(log.path) for log in self.logs)} ({self.result.ndata} points)"]
        for key, value in self.held.items():
            lines.append(f"held: {key} = {value:.6g}")
        lines.append(self.result.fit_report(truth=truth, labels=self._label))
        if self.parameters or self.extra:
            lines.append("[[Problem keys]]" if self.parameters else "[[Results]]")
            for p in self.parameters + self.extra:
                tag = "" if p.in_problem else " (no problem key)"
                line = f"    {p.name} = {p.value:.8g} +/- {p.stderr:.3g} {p.unit}{tag}"
                if p.name in truth:
                    true = float(truth[p.name])
                    z = (p.value - true) / p.stderr if p.stderr > 0 else float("nan")
                    line += f"  truth {true:.8g} (z = {z:+.2f})"
                lines.append(line)
        for warning in self.warnings:
            lines.append(f"warning: {warning}")
        for note in self.notes:
            lines.append(f"note: {note}")
        return "\n".join(lines)


def _x_names(law: Law) -> tuple[str, ...]:
    return law.inputs + tuple(law.optional_inputs) + law.constants


def _law_constants(law: Law, problem: Problem | None, log: Log, options: Mapping[str, float]) -> dict[str, float]:
    """Per-log constants of a law (problem with the log's ``# set:`` conditions, or options)."""
    out = {}
    need_problem = [c for c in law.constants if c not in options]
    if need_problem and problem is None:
        raise InputError(f"{law.name}: needs a problem file (--problem) for {', '.join(need_problem)}")
    prob = _log_problem(problem, log) if need_problem else None
    for name in law.constants:
        if name in options:
            out[name] = float(options[name])
        elif name in ("viscosity_pa_s", "density_kg_per_m3"):
            from fcopt.media import get_medium

            medium = get_medium(prob.gas.medium)
            rho = medium.density_kg_per_m3(prob.gas.inlet_pressure_pa, prob.gas.inlet_temperature_k)
            out["density_kg_per_m3"] = rho
            out["viscosity_pa_s"] = float(medium.viscosity_pa_s(rho, prob.gas.inlet_temperature_k))
        elif name == "diameter_m":
            out[name] = prob.cylinder.diameter_m
        elif name == "gap_length_m":
            out[name] = prob.piston.length_m
        elif name == "meter_diameter_m":
            out[name] = prob.upstream.pipe_diameter_m
        else:
            raise InputError(f"{law.name}: constant {name!r} must be given")
    return out


def _log_problem(problem: Problem, log: Log) -> Problem:
    """The problem under the log's ``# set:`` operating conditions (errors name the log)."""
    if not log.overrides:
        return problem
    values = dict(parse_override(o) for o in log.overrides)
    return with_values(problem, values, origin=f"{log.path} (# set:)")


def _motor_hold(problem: Problem | None, fixed: set[str], free: set[str]) -> tuple[dict, list[str]]:
    """Which of alpha / c the products law holds (from the problem), with notes."""
    if ALPHA_KEY in free or CURRENT_PER_VOLT_KEY in free:
        which = ALPHA_KEY if ALPHA_KEY in free else CURRENT_PER_VOLT_KEY
        raise InputError(f"--free {which}: without a current column i_a the force data determine only "
                         f"alpha*current_per_volt and alpha*magnetizing_current, not alpha itself; log i_a, or "
                         f"hold alpha (the default) or {CURRENT_PER_VOLT_KEY} (--fix {CURRENT_PER_VOLT_KEY})")
    if MAGNETIZING_CURRENT_KEY in free or MAGNETIZING_CURRENT_KEY in fixed:
        raise InputError(f"{MAGNETIZING_CURRENT_KEY}: without a current column i_a it is determined as alpha*I_S together with "
                         f"alpha; hold alpha or {CURRENT_PER_VOLT_KEY} instead")
    if problem is None:
        return {}, ["without a current log and a problem file, alpha, current_per_volt and magnetizing_current "
                    "cannot be told apart: only alpha*c and alpha*I_S are reported (give --problem to hold alpha)"]
    held = {}
    if CURRENT_PER_VOLT_KEY in fixed:
        held[CURRENT_PER_VOLT_KEY] = problem.get(CURRENT_PER_VOLT_KEY)
    if ALPHA_KEY in fixed or CURRENT_PER_VOLT_KEY not in fixed:
        held[ALPHA_KEY] = problem.get(ALPHA_KEY)
    note = ("without a current log only alpha*current_per_volt and alpha*magnetizing_current are identifiable "
            "(eq. 16 with I = c U); alpha and current_per_volt are not separable, nor alpha and I_S: held "
            + " and ".join(f"{k} = {v:g} from the problem" for k, v in held.items()))
    return held, [note]


#: Robust losses offered for the steady-state laws (as in scipy.optimize.least_squares).
ROBUST_LOSSES: tuple[str, ...] = ("soft_l1", "huber", "cauchy")

#: Standard deviation of a normal distribution over its median absolute deviation.
_MAD_TO_SD = 1.4826

#: f_scale over the noise level for 95 % asymptotic efficiency at normal errors (Huber's
#: 1.345 and the Cauchy 2.385 are the textbook constants; soft_l1's is computed the same
#: way, (E ψ')² / E ψ² = 0.95 under N(0, 1)).
ROBUST_TUNING: Mapping[str, float] = types.MappingProxyType({"soft_l1": 1.287, "huber": 1.345, "cauchy": 2.385})

#: The estimated f_scale is iterated until it changes by less than this (relative) ...
_SCALE_RTOL = 0.01
#: ... or this many robust fits were made.
_SCALE_MAX_FITS = 12


def robust_scale(residual: np.ndarray) -> float:
    """1.4826 x the median absolute residual: the noise level, unmoved by a few outliers."""
    r = np.abs(np.asarray(residual, dtype=float))
    return float(_MAD_TO_SD * np.median(r)) if r.size else float("nan")


def fit_law(law: str | Law, logs: Sequence[Log], problem: Problem | None = None, *, fix: Sequence[str] = (),
            free: Sequence[str] = (), start: Mapping[str, float] | None = None,
            options: Mapping[str, float] | None = None, loss: str = "linear",
            f_scale: float | None = None) -> LawFit:
    """Fit a built-in law to logs.

    Parameters
    ----------
    law : a :class:`Law` or its name (see :data:`LAWS`).
    logs : logs of the law's kind (concatenated).
    problem : gives start values, held values and constants (gas state, geometry); without
        it the law's defaults start the fit.
    fix : parameters held at their problem (or start) value in addition to the law's default.
    free : parameters of ``default_fixed`` to fit after all.
    start : start values overriding the problem's.
    options : law constants, e.g. ``{"max_flow_m3_per_h": 400.0}`` for the turbine meter.
    loss : ``"linear"`` (least squares) or a robust loss of :data:`ROBUST_LOSSES`, which
        downweights residuals beyond ``f_scale``.
    f_scale : residual scale of a robust loss in the unit of the law's output. By default
        :data:`ROBUST_TUNING` times the noise level (:func:`robust_scale` of the residuals),
        iterated from a least-squares fit to a fixed point of the robust fit.

    Raises
    ------
    DataFileError
        For logs without the law's columns or with fewer rows than free parameters.
    InputError
        For unknown parameter names or a combination the data cannot determine.
    """
    law = get_law(law)
    logs = tuple(logs)
    options = dict(options or {})
    if loss != "linear" and loss not in ROBUST_LOSSES:
        raise InputError(f"--loss {loss!r}: expected linear or one of {', '.join(ROBUST_LOSSES)}")
    if f_scale is not None and not (isinstance(f_scale, (int, float)) and math.isfinite(f_scale) and f_scale > 0):
        raise InputError(f"--f-scale {f_scale!r}: expected a positive residual scale in {law.output_unit}")
    if law.name == "turbine-indication":
        options.setdefault("max_flow_m3_per_h", problem.turbine.max_flow_m3_per_h if problem is not None
                           else DEFAULT_METER_MAX_FLOW_M3_PER_H)
    fixed, freed = set(fix), set(free)
    names = law.parameter_names
    motor_like = law.name == "motor-force-products"
    known = set(names) | ({ALPHA_KEY, CURRENT_PER_VOLT_KEY, MAGNETIZING_CURRENT_KEY} if motor_like else set())
    for n in fixed | freed:
        if n not in known:
            raise InputError(f"--fix/--free {n!r}: not a parameter of {law.name}; its parameters: {', '.join(names)}")
    used = [log for log in logs if all(log.has(c) for c in law.inputs + (law.output,))]
    if not used:
        raise DataFileError(f"{logs[0].path}: no log has the columns {', '.join(law.inputs + (law.output,))} "
                            f"of {law.name}")
    # data and per-row constants
    cols: dict[str, list] = {c: [] for c in law.inputs + tuple(law.optional_inputs) + (law.output,)}
    consts: dict[str, list] = {c: [] for c in law.constants}
    row_numbers, row_logs = [], []
    for k, log in enumerate(used):
        n = log.n_rows
        row_numbers.append(np.asarray(log.rows, dtype=int))
        row_logs.append(np.full(n, k, dtype=int))
        for c in law.inputs + (law.output,):
            cols[c].append(log[c])
        for c, default in law.optional_inputs.items():
            cols[c].append(log[c] if log.has(c) else np.full(n, default))
        for c, v in _law_constants(law, problem, log, options).items():
            consts[c].append(np.full(n, v))
    data = {c: np.concatenate(v) for c, v in cols.items()}
    constants = {c: np.concatenate(v) for c, v in consts.items()}

    held_problem: dict[str, float] = {}
    notes: list[str] = []
    p0: dict[str, float] = {}
    for par in law.parameters:
        value = par.start
        if problem is not None and par.in_problem:
            value = float(problem.get(par.name))
        p0[par.name] = value
    if motor_like:
        held_problem, extra_notes = _motor_hold(problem, fixed, freed)
        notes += extra_notes
        fixed -= {ALPHA_KEY, CURRENT_PER_VOLT_KEY}
        if problem is not None:
            alpha, c, i_s = problem.get(ALPHA_KEY), problem.get(CURRENT_PER_VOLT_KEY), problem.get(MAGNETIZING_CURRENT_KEY)
            p0["motor.alpha_times_current_per_volt"] = alpha * c
            p0["motor.alpha_times_magnetizing_current"] = alpha * i_s
            if ALPHA_KEY in held_problem and CURRENT_PER_VOLT_KEY in held_problem:
                fixed.add("motor.alpha_times_current_per_volt")
    p0.update(start or {})
    fixed_all = (set(law.default_fixed) - freed) | fixed
    bounds = {}
    for par in law.parameters:
        lo, hi = par.bounds
        if par.name.startswith("motor.alpha_times"):
            lo = 0.0
        if math.isfinite(lo) or math.isfinite(hi):
            value = p0[par.name]
            if not lo <= value <= hi:
                raise InputError(f"start value {par.name} = {value:g} outside its range [{lo:g}, {hi:g}]")
            bounds[par.name] = (lo, hi)
    n_rows = data[law.output].size
    n_free = len([n for n in names if n not in fixed_all])
    if n_free == 0:
        raise InputError(f"{law.name}: every parameter is held; nothing to fit")
    if n_rows < n_free:
        files = ", ".join(str(log.path) for log in used)
        raise DataFileError(f"{files}: {n_rows} data rows are fewer than the {n_free} free parameters of "
                            f"{law.name} ({', '.join(n for n in names if n not in fixed_all)})")
    xnames = _x_names(law)
    x = np.column_stack([data[c] if c in data else constants[c] for c in xnames])

    def model(xs, p):
        c = {name: xs[:, j] for j, name in enumerate(xnames) if name not in law.constants}
        k = {name: xs[:, j] for j, name in enumerate(xnames) if name in law.constants}
        return law.model(c, p, k)

    fixed_sorted = sorted(fixed_all, key=names.index)

    def solve(loss_name: str, scale: float, p_start: Mapping[str, float]):
        return curve_fit(model, x, data[law.output], dict(p_start), bounds=bounds, fixed=fixed_sorted,
                         loss=loss_name, f_scale=scale)

    if loss == "linear":
        result = solve("linear", 1.0, p0)
    elif f_scale is not None:
        result = solve(loss, float(f_scale), p0)
        notes.append(f"{loss} loss with f_scale = {f_scale:.4g} {law.output_unit} (given)")
    else:
        tuning = ROBUST_TUNING[loss]
        floor = 1e-12 * max(float(np.max(np.abs(data[law.output]))), 1.0)   # exact (noise-free) data
        scale = max(tuning * robust_scale(solve("linear", 1.0, p0).residual), floor)
        p_start: Mapping[str, float] = p0
        settled = False
        for _ in range(_SCALE_MAX_FITS):
            result = solve(loss, scale, p_start)
            new = max(tuning * robust_scale(result.residual), floor)
            settled = abs(new / scale - 1.0) < _SCALE_RTOL
            if settled:
                break
            scale, p_start = new, result.values
        converged = "" if settled else f" (not settled after {_SCALE_MAX_FITS} fits)"
        notes.append(f"{loss} loss with f_scale = {scale:.4g} {law.output_unit} = {tuning:g} x the noise level "
                     f"{scale / tuning:.4g} {law.output_unit} (1.4826 x the median absolute residual of the robust "
                     f"fit{converged}; {tuning:g} gives 95 % efficiency at normal errors)")
    xcol = ca.SX.sym("x", len(xnames))
    ps = ca.SX.sym("p", len(names))
    single = ca.Function("law_model", [xcol, ps], [model(xcol.T, {n: ps[i] for i, n in enumerate(names)})])

    # problem keys and reported quantities
    exprs: dict[str, Callable] = {}
    meta: dict[str, tuple[str, str, bool]] = {}
    for par in law.parameters:
        if par.name in fixed_all:
            continue
        exprs[par.name] = (lambda n: (lambda p: p[n]))(par.name)
        meta[par.name] = (par.unit, par.description, par.in_problem)
    if motor_like and held_problem:
        kc, ki = "motor.alpha_times_current_per_volt", "motor.alpha_times_magnetizing_current"
        if ALPHA_KEY in held_problem and CURRENT_PER_VOLT_KEY not in held_problem:
            alpha = held_problem[ALPHA_KEY]
            exprs[CURRENT_PER_VOLT_KEY] = lambda p, a=alpha: p[kc] / a
            exprs[MAGNETIZING_CURRENT_KEY] = lambda p, a=alpha: p[ki] / a
        elif CURRENT_PER_VOLT_KEY in held_problem and ALPHA_KEY not in held_problem:
            c_held = held_problem[CURRENT_PER_VOLT_KEY]
            exprs[ALPHA_KEY] = lambda p, c=c_held: p[kc] / c
            exprs[MAGNETIZING_CURRENT_KEY] = lambda p, c=c_held: p[ki] * c / p[kc]
        else:
            exprs[MAGNETIZING_CURRENT_KEY] = lambda p, a=held_problem[ALPHA_KEY]: p[ki] / a
        for key in (ALPHA_KEY, CURRENT_PER_VOLT_KEY, MAGNETIZING_CURRENT_KEY):
            if key in exprs:
                meta[key] = (schema_unit(key), schema_field(key).metadata["description"], True)
    fitted = propagate(result, exprs, meta, law.name)
    parameters = tuple(p for p in fitted if p.in_problem)
    extra = tuple(p for p in fitted if not p.in_problem)
    held = dict(held_problem)
    for n in sorted(fixed_all, key=names.index):
        held[n] = p0[n]
    if law.name == "turbine-indication":
        notes.append("eq. 18 is unchanged when a, A, B and 1 - b are multiplied by one factor: steady data "
                     "determine three combinations (a/B, A/B, (1 - b)/B), so turbine.coeff_b is held as the "
                     "normalisation (holding b instead leaves A and B correlated to |r| = 1.0000 whenever "
                     "B rho v v_max >> 1 - b, as for any real meter)")
        notes.append(f"maximum flow of the meter: {options['max_flow_m3_per_h']:g} m3/h")
    if result.at_bounds:
        where = ", ".join(f"{n} (unconstrained optimum {result.beyond_bounds.get(n, float('nan')):+.2g} standard "
                          f"errors beyond it)" for n in result.at_bounds)
        notes.append(f"at a bound of the problem schema: {where}; its standard error is that of the unconstrained "
                     f"linearisation")
    if result.unidentifiable:
        notes.append(result.unidentifiable)
    elif result.identifiability.correlated_pairs:
        notes.append(result.identifiability.explanation)
    rows = np.concatenate(row_numbers)
    row_log = np.concatenate(row_logs)
    warnings = _outlier_warnings(law, result, used, data, rows, row_log)
    return LawFit(law=law, result=result, logs=tuple(used), data=types.MappingProxyType(data),
                  constants=types.MappingProxyType(constants), parameters=parameters, extra=extra,
                  held=types.MappingProxyType(held), notes=tuple(notes), _model=single, rows=rows,
                  row_log=row_log, warnings=warnings)


def _outlier_warnings(law: Law, result: FitResult, logs: Sequence[Log], data: Mapping[str, np.ndarray],
                      rows: np.ndarray, row_log: np.ndarray) -> tuple[str, ...]:
    """One line naming the file rows the outlier test flags (none: no warning)."""
    st = result.studentized
    if not st.outliers:
        return ()
    shown = []
    for i in st.outliers[:5]:
        shown.append(f"{logs[int(row_log[i])].path}: row {int(rows[i])} ({law.output} {data[law.output][i]:.6g}, "
                     f"fit {result.best_fit[i]:.6g}, studentised {studentized_text(st.external[i])})")
    more = f" and {len(st.outliers) - 5} more" if len(st.outliers) > 5 else ""
    advice = (f"the {result.loss} loss downweights them" if result.loss != "linear"
              else "check these rows, or refit with --loss soft_l1 to downweight them")
    n = len(st.outliers)
    return (f"{law.name}: {n} outlier{'s' if n > 1 else ''} (|studentised residual| > {st.threshold:.3g}, the "
            f"Bonferroni {st.alpha:.0%} limit for {result.ndata} points): {'; '.join(shown)}{more}; {advice}",)


def fit_laws(kind: str, logs: Sequence[Log], problem: Problem | None = None, *, fix: Sequence[str] = (),
             free: Sequence[str] = (), leakage_law: str | None = None,
             options: Mapping[str, float] | None = None,
             start: Mapping[str, float] | None = None, loss: str = "linear",
             f_scale: float | Mapping[str, float] | None = None) -> tuple[LawFit, ...]:
    """Fit every law a log kind calls for (see :func:`laws_for`).

    ``fix``, ``free`` and ``start`` names that belong to none of the laws are an error; each
    law takes the names that are its own. ``loss`` applies to every law; ``f_scale`` is a
    number for every law (in the unit of each law's output), or a mapping from output
    columns (``force_n``, ``i_a``, ...) to scales, the others estimated (:func:`fit_law`).
    """
    laws = laws_for(kind, logs, problem, leakage_law)
    if not laws:
        raise DataFileError(f"{logs[0].path}: the logs have no columns any {kind} law fits")
    if isinstance(f_scale, Mapping):
        outputs = {law.output for law in laws}
        for column in f_scale:
            if column not in outputs:
                raise InputError(f"--f-scale {column}=...: not the output of a law fitted here; outputs: "
                                 f"{', '.join(sorted(outputs))}")
    if f_scale is not None and loss == "linear":
        raise InputError("--f-scale: a setting of a robust loss; give --loss soft_l1, huber or cauchy")
    owned = set()
    for law in laws:
        owned |= set(law.parameter_names)
        if law.name == "motor-force-products":
            owned |= {ALPHA_KEY, CURRENT_PER_VOLT_KEY, MAGNETIZING_CURRENT_KEY}
    for n in list(fix) + list(free) + list(start or {}):
        if n not in owned:
            raise InputError(f"--fix/--free {n!r}: not a parameter of {', '.join(law.name for law in laws)}; "
                             f"parameters: {', '.join(sorted(owned))}")
    fits = []
    for law in laws:
        own = set(law.parameter_names) | ({ALPHA_KEY, CURRENT_PER_VOLT_KEY, MAGNETIZING_CURRENT_KEY} if law.name == "motor-force-products" else set())
        scale = f_scale.get(law.output) if isinstance(f_scale, Mapping) else f_scale
        fits.append(fit_law(law, logs, problem, fix=[n for n in fix if n in own],
                            free=[n for n in free if n in own], options=options,
                            start={k: v for k, v in (start or {}).items() if k in law.parameter_names},
                            loss=loss, f_scale=scale))
    return tuple(fits)


def check_fit(fit) -> None:
    """Raise for a fit whose numbers would mean nothing.

    SolverError if the solver did not converge; InputError (bad input: the logs cannot
    determine the free parameters) if the Jacobian is rank-deficient or two free parameters
    are correlated beyond ``HIGH_CORRELATION`` (0.99), naming them.
    """
    res = fit.result
    # identifiability first: a fit that cannot determine its parameters often does not
    # converge either, and the reason is the more useful message
    if res.unidentifiable:
        raise InputError(f"{fit.name}: {res.unidentifiable}")
    pairs = res.identifiability.correlated_pairs
    if pairs:
        text = ", ".join(f"{a} and {b} (r = {r:+.5f})" for a, b, r in pairs)
        raise InputError(f"{fit.name}: the logs cannot separate {text}; hold one of each pair (--fix) or add logs "
                         f"that tell them apart (e.g. runs at other voltages)")
    if not res.success:
        raise SolverError(f"{fit.name}: the least-squares fit did not converge: {res.message}")


#: A fitted value on a bound of its schema range is refused when the unconstrained optimum
#: lies more than this many standard errors beyond the bound: a true value at a physical
#: limit (a linear flow sensor's c = 0) ends on it in half of all noise draws, but beyond
#: 3 standard errors in only 0.13 % of them.
BOUND_Z_LIMIT = 3.0

#: A strictly positive quantity (its schema range excludes zero) whose standard error
#: exceeds this fraction of its value is not determined by the logs: the value is not told
#: apart from zero by one standard error.
MAX_RELATIVE_STDERR = 1.0


def fragment_refusals(fit) -> tuple[str, ...]:
    """Reasons not to write ``fit`` into ``fitted.toml`` (empty: nothing against it).

    A parameter on a bound of its range that the data push against it (the unconstrained
    optimum more than :data:`BOUND_Z_LIMIT` standard errors beyond), and a fitted problem
    key whose range excludes zero with a relative standard error above
    :data:`MAX_RELATIVE_STDERR`. Works for law and dynamic fits.
    """
    res = fit.result
    out = []
    # law fits: every parameter shapes the written keys (products map to c and I_S);
    # dynamic fits: the problem keys (valve switching times are nuisance parameters)
    relevant = set(res.var_names) if hasattr(fit, "law") else {p.name for p in fit.parameters}
    for name in res.at_bounds:
        if name not in relevant:
            continue
        z = res.beyond_bounds.get(name, float("nan"))
        if z <= BOUND_Z_LIMIT:
            continue
        lo, hi = res.bounds[name]
        value = res.values[name]
        bound = lo if abs(value - lo) <= abs(value - hi) else hi
        why = (f"the data push it there (the unconstrained optimum lies {z:.3g} standard errors beyond)"
               if math.isfinite(z) else "without a standard error to tell whether the data push it there")
        out.append(f"{fit.name}: {name} = {value:.6g} sits on its bound {bound:g}, {why}")
    for p in fit.parameters:
        if not (p.in_problem and excludes_zero(p.name)):
            continue
        if not p.stderr <= MAX_RELATIVE_STDERR * abs(p.value):
            rel = f"{100.0 * p.stderr / abs(p.value):.3g} %" if p.value != 0 else "infinite"
            out.append(f"{fit.name}: {p.name} = {p.value:.6g} +- {p.stderr:.3g} {p.unit}: relative standard error "
                       f"{rel} (> {100.0 * MAX_RELATIVE_STDERR:g} %), the logs do not determine it")
    return tuple(out)
