"""Built-in laws of the rig, fitted to steady-state logs with the least-squares core.

Every law calls the component functions of :mod:`fcopt.components` (the physics is written
once) and names its parameters by problem-file keys, so a fitted value goes straight into a
``fitted.toml`` fragment. The laws (paper equations in brackets):

========================  ===========================================  =====================
law                       log columns                                   fitted keys
========================  ===========================================  =====================
``motor-force`` (16)      u_v, v_m_per_s, i_a -> force_n               alpha, I_S, v_S, F_F
``motor-current``         u_v -> i_a (V/f characteristic I = c U)       c
``motor-force-products``  u_v, v_m_per_s -> force_n (no current)        alpha c, alpha I_S, v_S, F_F
``leakage-sqrt`` (4)      dp_pa -> leak_m3_per_h                        a, b
``leakage-sensor`` (5)    sensor_v_m_per_s -> leak_m3_per_h             c, d
``leakage-gap``           dp_pa (, v_m_per_s) -> leak_m3_per_h          gap (eccentricity, entry loss)
``turbine-indication``    flow_true, density -> flow_indicated (18)     turbine.a, b, coeff_a (coeff_b held)
``turbine-loss`` (17)     flow_true, density -> meter_dp_pa             meter zeta
========================  ===========================================  =====================

Without a current log only products are identifiable: with I = c U, eq. (16) reads
``F = alpha c (U v_S - v) - alpha I_S (v_S - v/U) + F_F``, so force, velocity and voltage
determine ``alpha c``, ``alpha I_S``, ``v_S`` and ``F_F`` but not alpha apart from c. The
``motor-force-products`` law fits those four and maps them to problem keys by holding alpha
(or, on request, c) at its problem value, and says so.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.stats

from fcopt.components import leakage, motor, turbine
from fcopt.errors import DataFileError, InputError, SolverError
from fcopt.fit.core import FitResult, curve_fit
from fcopt.fit.report import studentized_text
from fcopt.fit.result import MAX_SUMMARY_OUTLIERS
from fcopt.fit.logs import Log
from fcopt.problem import Problem, parse_override, with_values

INF = float("inf")


# --------------------------------------------------------------------------------------
# Parameters and their propagation to problem keys
# --------------------------------------------------------------------------------------


def schema_field(key: str) -> dataclasses.Field:
    """The problem-schema declaration (unit, range, meaning) of ``section.key``."""
    section, name = key.split(".")
    cls = typing.get_type_hints(Problem)[section]
    return {f.name: f for f in dataclasses.fields(cls)}[name]


def schema_bounds(key: str) -> tuple[float, float]:
    """Allowed range of a problem key (the fit's bounds, so fitted values load again)."""
    meta = schema_field(key).metadata
    lo = -INF if meta["minimum"] is None else float(meta["minimum"])
    hi = INF if meta["maximum"] is None else float(meta["maximum"])
    return lo, hi


def schema_unit(key: str) -> str:
    """Unit of a problem key."""
    return schema_field(key).metadata["unit"]


def is_problem_key(name: str) -> bool:
    """True if ``name`` (``section.key``) is a key of the problem schema."""
    try:
        schema_field(name)
    except (KeyError, ValueError):
        return False
    return True


def excludes_zero(key: str) -> bool:
    """True if the schema's range of ``key`` excludes zero (a strictly positive quantity)."""
    meta = schema_field(key).metadata
    lo, hi = meta["minimum"], meta["maximum"]
    if lo is not None and (lo > 0.0 or (lo == 0.0 and meta["exclusive_minimum"])):
        return True
    return hi is not None and hi < 0.0


@dataclass(frozen=True)
class FittedParameter:
    """A fitted (or derived) quantity with its uncertainty.

    Attributes
    ----------
    name : problem-file key (``motor.sync_velocity_m_per_s_v``) or, for quantities without
        one, a dotted name (``turbine.coeff_a``, ``motor.alpha_times_current_per_volt``).
    value, stderr : estimate and standard error (nan when unavailable).
    ci95 : 95 % interval (Student's t with the fit's degrees of freedom).
    unit, description : for reports.
    in_problem : True if ``name`` is a problem-file key (goes into ``fitted.toml``).
    source : the law or fit that produced it.
    """

    name: str
    value: float
    stderr: float
    ci95: tuple[float, float]
    unit: str
    description: str
    in_problem: bool
    source: str

    @property
    def relative_stderr(self) -> float:
        """stderr / |value| (nan for a zero value)."""
        return self.stderr / abs(self.value) if self.value != 0 else float("nan")

    def to_dict(self) -> dict:
        """JSON-safe form (``fit.json``)."""
        return {"value": self.value, "stderr": self.stderr, "ci95": list(self.ci95), "unit": self.unit,
                "description": self.description, "in_problem": self.in_problem, "source": self.source}


def t_quantile(result: FitResult) -> float:
    """The factor of the 95 % intervals of ``result`` (as the core computes them)."""
    if result.absolute_sigma or result.nfree <= 0:
        return float(scipy.stats.norm.ppf(0.975))
    return float(scipy.stats.t.ppf(0.975, result.nfree))


def propagate(result: FitResult, exprs: Mapping[str, Callable[[Mapping], object]],
              meta: Mapping[str, tuple[str, str, bool]], source: str) -> tuple[FittedParameter, ...]:
    """Quantities derived from fitted values, with standard errors by the delta method.

    Parameters
    ----------
    result : the fit.
    exprs : name -> function of a mapping (parameter name -> CasADi symbol) returning the
        quantity (e.g. ``lambda p: p["k"] / 89.0``).
    meta : name -> (unit, description, in_problem).
    source : recorded in each result.
    """
    names = result.names
    syms = {n: ca.SX.sym(n.replace(".", "_")) for n in names}
    vec = ca.vertcat(*[syms[n] for n in names])
    free = [names.index(n) for n in result.var_names]
    values = np.array([result.values[n] for n in names])
    q = t_quantile(result)
    out = []
    for name, fn in exprs.items():
        expr = ca.SX(fn(types.MappingProxyType(syms)))
        f = ca.Function("derived", [vec], [expr, ca.jacobian(expr, vec)])
        val, jac = f(values)
        val = float(val)
        if result.covar is None:
            err = float("nan")
        else:
            g = np.array(jac).ravel()[free]
            err = float(math.sqrt(max(float(g @ result.covar @ g), 0.0)))
        ci = (val - q * err, val + q * err) if math.isfinite(err) else (float("nan"), float("nan"))
        unit, desc, in_problem = meta[name]
        out.append(FittedParameter(name, val, err, ci, unit, desc, in_problem, source))
    return tuple(out)


# --------------------------------------------------------------------------------------
# Law declarations
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LawParameter:
    """One parameter of a law.

    Attributes
    ----------
    name : problem-file key where the value belongs, or a dotted name without one.
    unit, description : for reports.
    start : start value when no problem file gives one (the bundled problems' values).
    in_problem : whether ``name`` is a problem-file key.
    """

    name: str
    unit: str
    description: str
    start: float
    in_problem: bool = True

    @property
    def bounds(self) -> tuple[float, float]:
        """The schema's range for a problem key, else unbounded."""
        return schema_bounds(self.name) if self.in_problem else (-INF, INF)


@dataclass(frozen=True)
class Law:
    """A steady-state law of the rig, fitted with :func:`fit_law`.

    Attributes
    ----------
    name : identifier (``motor-force``).
    title : readable name with the paper's equation.
    kind : log kind it is fitted to.
    inputs : log columns the law is a function of.
    optional_inputs : log columns used if present, with their default value otherwise.
    output : log column it predicts.
    output_unit : unit of the output.
    parameters : the law's parameters.
    default_fixed : parameters held unless freed.
    constants : names of per-row constants the law takes from the problem (gas state,
        geometry) or from options (meter maximum flow).
    """

    name: str
    title: str
    kind: str
    inputs: tuple[str, ...]
    output: str
    output_unit: str
    parameters: tuple[LawParameter, ...]
    model: Callable = field(repr=False)
    optional_inputs: Mapping[str, float] = field(default_factory=dict)
    default_fixed: tuple[str, ...] = ()
    constants: tuple[str, ...] = ()

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Names of the parameters, in order."""
        return tuple(p.name for p in self.parameters)

    def parameter(self, name: str) -> LawParameter:
        """The declaration of one parameter."""
        return {p.name: p for p in self.parameters}[name]


def _motor_force(c, p, k):
    return motor.motor_force_n(c["v_m_per_s"], c["u_v"], p["motor.alpha_n_s_v_per_m_a"], c["i_a"],
                               p["motor.magnetizing_current_a"], p["motor.sync_velocity_m_per_s_v"],
                               p["motor.friction_force_n"])


def _motor_current(c, p, k):
    # the V/f characteristic I = c U (I_0 = 0): the law the fit determines
    return motor.motor_current_a(c["u_v"], 0.0, p["motor.current_per_volt_a_per_v"])


def _motor_force_products(c, p, k):
    # eq. 16 with alpha normalised to 1: the current c U then carries alpha c and I_S
    # carries alpha I_S, the two combinations that force data determine
    current = motor.motor_current_a(c["u_v"], 0.0, p["motor.alpha_times_current_per_volt"])
    return motor.motor_force_n(c["v_m_per_s"], c["u_v"], 1.0, current, p["motor.alpha_times_magnetizing_current"],
                               p["motor.sync_velocity_m_per_s_v"], p["motor.friction_force_n"])


def _leak_sqrt(c, p, k):
    # exact law (width 0): the smoothing width is a setting of the dynamic model only
    return 3600.0 * leakage.leak_volume_flow_sqrt_law(c["dp_pa"], p["leakage.a_m3_per_s_sqrt_pa"],
                                                      p["leakage.b_m3_per_s"], 0.0)


def _leak_sensor(c, p, k):
    return 3600.0 * leakage.leak_volume_flow_from_sensor(c["sensor_v_m_per_s"], p["leakage.sensor_c_m_s"],
                                                         p["leakage.sensor_d_m2"])


def _leak_gap(c, p, k):
    return 3600.0 * leakage.leak_volume_flow_annular_gap(
        c["dp_pa"], c["v_m_per_s"], k["viscosity_pa_s"], k["density_kg_per_m3"], k["diameter_m"],
        p["leakage.gap_m"], k["gap_length_m"], p["leakage.gap_eccentricity"], p["leakage.gap_entry_zeta"], 0.0)


def _turbine_indication(c, p, k):
    return turbine.turbine_indicated_flow_m3_per_h(c["flow_true_m3_per_h"], c["density_kg_per_m3"], p["turbine.a"],
                                                   p["turbine.b"], p["turbine.coeff_a"], p["turbine.coeff_b"],
                                                   k["max_flow_m3_per_h"])


def _turbine_loss(c, p, k):
    return turbine.turbine_pressure_loss_pa(p["upstream.meter_zeta"], c["density_kg_per_m3"],
                                            c["flow_true_m3_per_h"], k["meter_diameter_m"])


_ALPHA = "motor.alpha_n_s_v_per_m_a"
_C = "motor.current_per_volt_a_per_v"
_IS = "motor.magnetizing_current_a"
_VS = "motor.sync_velocity_m_per_s_v"
_FF = "motor.friction_force_n"


def _p(key: str, start: float, description: str) -> LawParameter:
    return LawParameter(key, schema_unit(key), description, start)


LAWS: Mapping[str, Law] = types.MappingProxyType({law.name: law for law in (
    Law("motor-force", "linear-motor force law (paper eq. 16) with the logged current", "motor",
        ("u_v", "v_m_per_s", "i_a"), "force_n", "N",
        (_p(_ALPHA, 89.0, "motor constant alpha"), _p(_IS, 3.88, "magnetising current I_S"),
         _p(_VS, 0.3725, "normalised synchronous velocity v_S"), _p(_FF, 0.0, "force offset F_F")),
        _motor_force),
    Law("motor-current", "inverter V/f characteristic I = c U", "motor", ("u_v",), "i_a", "A",
        (_p(_C, 4.835, "motor current per volt c"),), _motor_current),
    Law("motor-force-products", "linear-motor force law (paper eq. 16) without a current log", "motor",
        ("u_v", "v_m_per_s"), "force_n", "N",
        (LawParameter("motor.alpha_times_current_per_volt", "N s/m", "alpha c (slope of force over v)",
                      89.0 * 4.835, in_problem=False),
         LawParameter("motor.alpha_times_magnetizing_current", "N s V/m", "alpha I_S", 89.0 * 3.88, in_problem=False),
         _p(_VS, 0.3725, "normalised synchronous velocity v_S"), _p(_FF, 0.0, "force offset F_F")),
        _motor_force_products),
    Law("leakage-sqrt", "leakage against dp (paper eq. 4)", "leakage", ("dp_pa",), "leak_m3_per_h", "m3/h",
        (_p("leakage.a_m3_per_s_sqrt_pa", 7e-5, "coefficient a"), _p("leakage.b_m3_per_s", 2e-5, "coefficient b")),
        _leak_sqrt),
    Law("leakage-sensor", "leakage against the flow-sensor velocity (paper eq. 5)", "leakage",
        ("sensor_v_m_per_s",), "leak_m3_per_h", "m3/h",
        (_p("leakage.sensor_c_m_s", 0.0, "coefficient c"), _p("leakage.sensor_d_m2", 1e-3, "coefficient d")),
        _leak_sensor),
    Law("leakage-gap", "leakage through the laminar annular gap", "leakage", ("dp_pa",), "leak_m3_per_h", "m3/h",
        (_p("leakage.gap_m", 3.8e-4, "radial gap h"), _p("leakage.gap_eccentricity", 0.0, "relative eccentricity"),
         _p("leakage.gap_entry_zeta", 1.5, "entry + exit loss coefficient")),
        _leak_gap, optional_inputs={"v_m_per_s": 0.0},
        default_fixed=("leakage.gap_eccentricity", "leakage.gap_entry_zeta"),
        constants=("viscosity_pa_s", "density_kg_per_m3", "diameter_m", "gap_length_m")),
    Law("turbine-indication", "turbine meter indicated against true flow (paper eq. 18)", "turbine",
        ("flow_true_m3_per_h", "density_kg_per_m3"), "flow_indicated_m3_per_h", "m3/h",
        (LawParameter("turbine.a", "-", "coefficient a of eq. 18", 0.0),
         LawParameter("turbine.b", "-", "coefficient b of eq. 18", 0.0),
         LawParameter("turbine.coeff_a", "h2/(kg m3)", "coefficient A of eq. 18", 0.02),
         LawParameter("turbine.coeff_b", "h2/(kg m3)", "coefficient B of eq. 18 (held: it normalises the "
                      "other three, see the turbine module)", 0.02)),
        _turbine_indication, default_fixed=("turbine.coeff_b",), constants=("max_flow_m3_per_h",)),
    Law("turbine-loss", "turbine-meter pressure loss (paper eq. 17)", "turbine",
        ("flow_true_m3_per_h", "density_kg_per_m3"), "meter_dp_pa", "Pa",
        (_p("upstream.meter_zeta", 12.0, "loss coefficient on the pipe velocity"),),
        _turbine_loss, constants=("meter_diameter_m",)),
)})

#: Default maximum flow of the turbine meter: a G250 DN100 meter (400 m3/h), the size for the
#: prototype's DN100 feed pipe. Only a convention: v_max rescales b in eq. 18.
DEFAULT_METER_MAX_FLOW_M3_PER_H = 400.0


def get_law(name: str | Law) -> Law:
    """A built-in law by name (or the law itself)."""
    if isinstance(name, Law):
        return name
    if name not in LAWS:
        raise InputError(f"law {name!r}: expected one of {', '.join(LAWS)}")
    return LAWS[name]


def laws_for(kind: str, logs: Sequence[Log], problem: Problem | None = None,
             leakage_law: str | None = None) -> tuple[Law, ...]:
    """The laws a log kind calls for, chosen by the columns the logs have.

    motor: ``motor-force`` + ``motor-current`` if every log has ``i_a``, else
    ``motor-force-products``. leakage: ``leakage-sensor`` for logs with a sensor column,
    and ``leakage-sqrt`` or ``leakage-gap`` (``leakage_law``, default the problem's
    ``[leakage] model``) for logs with ``dp_pa``. turbine: ``turbine-indication`` and/or
    ``turbine-loss`` by the columns present.
    """
    def all_have(col):
        return all(log.has(col) for log in logs)

    def any_have(col):
        return any(log.has(col) for log in logs)

    if kind == "motor":
        if any_have("i_a") and not all_have("i_a"):
            missing = next(log.path for log in logs if not log.has("i_a"))
            raise DataFileError(f"{missing}: missing column 'i_a' that the other motor logs have; fit logs with and "
                                f"without currents separately")
        return (LAWS["motor-force"], LAWS["motor-current"]) if all_have("i_a") else (LAWS["motor-force-products"],)
    if kind == "leakage":
        out = []
        if any_have("dp_pa"):
            choice = leakage_law or (problem.leakage.model if problem is not None else "sqrt-law")
            names = {"sqrt-law": "leakage-sqrt", "annular-gap": "leakage-gap"}
            if choice not in names:
                raise InputError(f"--law {choice!r}: expected sqrt-law or annular-gap")
            out.append(LAWS[names[choice]])
        if any_have("sensor_v_m_per_s"):
            out.append(LAWS["leakage-sensor"])
        return tuple(out)
    if kind == "turbine":
        out = []
        if any_have("flow_indicated_m3_per_h"):
            out.append(LAWS["turbine-indication"])
        if any_have("meter_dp_pa"):
            out.append(LAWS["turbine-loss"])
        return tuple(out)
    raise InputError(f"log kind {kind!r}: no steady-state laws (run logs are fitted with `fcopt fit dynamic`)")


# --------------------------------------------------------------------------------------
# Fitting
# --------------------------------------------------------------------------------------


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
    if _ALPHA in free or _C in free:
        which = _ALPHA if _ALPHA in free else _C
        raise InputError(f"--free {which}: without a current column i_a the force data determine only "
                         f"alpha*current_per_volt and alpha*magnetizing_current, not alpha itself; log i_a, or "
                         f"hold alpha (the default) or {_C} (--fix {_C})")
    if _IS in free or _IS in fixed:
        raise InputError(f"{_IS}: without a current column i_a it is determined as alpha*I_S together with "
                         f"alpha; hold alpha or {_C} instead")
    if problem is None:
        return {}, ["without a current log and a problem file, alpha, current_per_volt and magnetizing_current "
                    "cannot be told apart: only alpha*c and alpha*I_S are reported (give --problem to hold alpha)"]
    held = {}
    if _C in fixed:
        held[_C] = problem.get(_C)
    if _ALPHA in fixed or _C not in fixed:
        held[_ALPHA] = problem.get(_ALPHA)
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
    known = set(names) | ({_ALPHA, _C, _IS} if motor_like else set())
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
        fixed -= {_ALPHA, _C}
        if problem is not None:
            alpha, c, i_s = problem.get(_ALPHA), problem.get(_C), problem.get(_IS)
            p0["motor.alpha_times_current_per_volt"] = alpha * c
            p0["motor.alpha_times_magnetizing_current"] = alpha * i_s
            if _ALPHA in held_problem and _C in held_problem:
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
        if _ALPHA in held_problem and _C not in held_problem:
            alpha = held_problem[_ALPHA]
            exprs[_C] = lambda p, a=alpha: p[kc] / a
            exprs[_IS] = lambda p, a=alpha: p[ki] / a
        elif _C in held_problem and _ALPHA not in held_problem:
            c_held = held_problem[_C]
            exprs[_ALPHA] = lambda p, c=c_held: p[kc] / c
            exprs[_IS] = lambda p, c=c_held: p[ki] * c / p[kc]
        else:
            exprs[_IS] = lambda p, a=held_problem[_ALPHA]: p[ki] / a
        for key in (_ALPHA, _C, _IS):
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
            owned |= {_ALPHA, _C, _IS}
    for n in list(fix) + list(free) + list(start or {}):
        if n not in owned:
            raise InputError(f"--fix/--free {n!r}: not a parameter of {', '.join(law.name for law in laws)}; "
                             f"parameters: {', '.join(sorted(owned))}")
    fits = []
    for law in laws:
        own = set(law.parameter_names) | ({_ALPHA, _C, _IS} if law.name == "motor-force-products" else set())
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
