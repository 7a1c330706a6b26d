"""The uncertainty budget of f: input quantities, GUM propagation, Monte Carlo (JCGM 101).

Every input of the data reduction that is not exactly known is a :class:`Quantity` with its
estimate, its probability distribution (a Gaussian part, a rectangular part from a
resolution, a triangular part from an unknown pulse phase at both ends) and whether it
changes from run to run (``random``) or is the same in every run of the rig
(``systematic``: calibrations, coefficients, geometry). The quantities are independent by
construction: an error common to several readings (a sensor's offset) is its own quantity.

* :func:`gum_budget`: the law of propagation of uncertainty (JCGM 100, eq. 10) with exact
  sensitivity coefficients from algorithmic differentiation of the data reduction; the
  table of quantity, value, u, sensitivity, contribution and share.
* :func:`monte_carlo`: the propagation of distributions (JCGM 101) by re-evaluating the
  data reduction on the same record for draws of all quantities, with the adaptive
  procedure of JCGM 101 §7.9, the probabilistically symmetric and the shortest 95 %
  coverage intervals.
* :func:`compare_budgets`: whether the two agree; if they do not, which quantities make the
  reduction non-linear over their uncertainty and which result to use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from fcopt.calibration.instruments import Instruments, Readings
from fcopt.calibration.record import CalibrationRecord
from fcopt.calibration.reduction import Corrections, ReductionData, ReductionFunction
from fcopt.components import leakage as leakage_laws
from fcopt.errors import InputError

#: Coverage factor of the expanded uncertainty (JCGM 100 G.6.6: k = 2 for about 95 %, all
#: inputs being Type B without stated degrees of freedom).
COVERAGE_FACTOR = 2.0


def _sqrt(x):
    """sqrt of a number or of a CasADi expression (the budget is also built on an optimiser's symbols)."""
    return ca.sqrt(x) if isinstance(x, (ca.SX, ca.MX)) else math.sqrt(x)


@dataclass(frozen=True)
class Quantity:
    """One input quantity of the data reduction.

    Attributes
    ----------
    name : key in the data reduction.
    label : what it is, for tables.
    unit : its unit.
    value : its estimate (the reading, or 0 for an error term such as a sensor's offset).
    u_normal : standard deviation of its Gaussian part.
    half_width : half-width of its rectangular part (resolution).
    triangular_half_width : half-width of its triangular part (a count with unknown phase
        at both ends).
    kind : "random" (new in every run) or "systematic" (the same in every run).
    source : where the uncertainty comes from.
    """

    name: str
    label: str
    unit: str
    value: float
    u_normal: float = 0.0
    half_width: float = 0.0
    triangular_half_width: float = 0.0
    kind: str = "systematic"
    source: str = ""

    @property
    def u(self) -> float:
        """Standard uncertainty (JCGM 100 4.3.7 for the rectangular, 4.3.9 for the triangular part).

        A CasADi expression when the parts are (see :func:`window_quantities`).
        """
        return _sqrt(self.u_normal ** 2 + self.half_width ** 2 / 3.0 + self.triangular_half_width ** 2 / 6.0)

    @property
    def distribution(self) -> str:
        """Name of its distribution (for tables)."""
        parts = [n for n, v in (("normal", self.u_normal), ("rectangular", self.half_width),
                                ("triangular", self.triangular_half_width)) if v > 0]
        return "+".join(parts) if parts else "exact"

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws from its distribution."""
        x = np.full(n, self.value, dtype=float)
        if self.u_normal > 0:
            x += rng.normal(0.0, self.u_normal, n)
        if self.half_width > 0:
            x += rng.uniform(-self.half_width, self.half_width, n)
        if self.triangular_half_width > 0:
            b = self.triangular_half_width
            x += rng.triangular(-b, 0.0, b, n)
        return x


def reduction_data(readings: Readings, record: CalibrationRecord, corrections: Corrections) -> ReductionData:
    """The non-uncertain numbers of a run for the data reduction."""
    keep = readings.weights_s != 0
    stored = record.pipe_volume_m3 + record.bore_area_m2 * record.dead_length_m
    lk = record.leakage
    rho_m = float(np.mean(record["meter_density_kg_per_m3"]))
    rho_c = float(np.mean(record["volume1_density_kg_per_m3"]))
    pulses_in_window = int(np.count_nonzero((readings.pulse_times_s > readings.t_start_s)
                                            & (readings.pulse_times_s <= readings.t_end_s)))
    return ReductionData(pulse_intervals=readings.pulse_intervals, pulses_in_window=pulses_in_window,
                         dp_pa=readings.dp_pa[keep], flow_sensor_m_per_s=readings.flow_sensor_m_per_s[keep],
                         weights_s=readings.weights_s[keep], dp_width_pa=float(lk["dp_width_pa"]),
                         pipe_fraction=record.pipe_volume_m3 / stored if stored > 0 else 0.0,
                         medium=record.medium, rho_guess_meter=rho_m, rho_guess_cylinder=rho_c)


def _leak_noise_u(data: ReductionData, corrections: Corrections, record: CalibrationRecord,
                  instruments: Instruments) -> float:
    """Standard uncertainty of the leak volume from the noise of the samples it integrates.

    Independent noise sigma on every sample gives u = sigma sqrt(sum (w_k dL/dx_k)^2), with
    dL/dx the slope of the leakage law at each reading.
    """
    ins = instruments.section
    lk = record.leakage
    x = ca.SX.sym("x")
    if corrections.leakage == "dp":
        law = leakage_laws.leak_volume_flow_sqrt_law(x, lk["a"], lk["b"], data.dp_width_pa)
        samples, sigma = data.dp_pa, ins.dp_noise_pa
    else:
        law = ca.sign(x) * leakage_laws.leak_volume_flow_from_sensor(ca.fabs(x), lk["c"], lk["d"])
        samples, sigma = data.flow_sensor_m_per_s, ins.flow_sensor_noise_m_per_s
    if sigma <= 0 or samples.size == 0:
        return 0.0
    slope = ca.Function("slope", [x], [ca.jacobian(law, x)]).map(samples.size)
    d = np.asarray(slope(samples.reshape(1, -1))).ravel()
    return float(sigma * math.sqrt(np.sum((data.weights_s * d) ** 2)))


def budget_quantities(readings: Readings, record: CalibrationRecord, meter_pulses_per_m3: float,
                      instruments: Instruments, corrections: Corrections, data: ReductionData) -> list[Quantity]:
    """The input quantities of one run's data reduction (see :class:`Quantity`)."""
    noise_u = _leak_noise_u(data, corrections, record, instruments) if corrections.leakage != "none" else 0.0
    return window_quantities(readings, record, meter_pulses_per_m3, instruments, corrections,
                             pulses_in_window=float(data.pulses_in_window), leak_noise_u=noise_u)


def window_quantities(readings, record, meter_pulses_per_m3: float, instruments: Instruments,
                      corrections: Corrections, *, pulses_in_window, leak_noise_u) -> list[Quantity]:
    """The quantities of :func:`budget_quantities` from a window's readings, numbers or CasADi expressions.

    ``readings`` needs the attributes of :class:`Readings` the budget uses (trigger times and
    positions, p and T at the triggers and their means, ``n_window_samples``) and ``record``
    the geometry and leakage coefficients of :class:`CalibrationRecord`; their values may be
    expressions of an optimiser's variables, which makes every value and u an expression too
    (the differentiable budget of :mod:`fcopt.design.uncertainty_objective`).
    ``leak_noise_u`` is the leak volume's uncertainty from the noise of the samples it
    integrates.
    """
    ins = instruments.section
    res_t = ins.counter_resolution_s / 2.0
    res_s = ins.position_resolution_m / 2.0
    q = [
        Quantity("s_start", "piston position at the start trigger", "m", readings.s_start_m, ins.position_noise_m,
                 res_s, kind="random", source="[instruments] position_noise_m, position_resolution_m"),
        Quantity("s_end", "piston position at the end trigger", "m", readings.s_end_m, ins.position_noise_m,
                 res_s, kind="random", source="[instruments] position_noise_m, position_resolution_m"),
        Quantity("position_scale", "scale factor of the position measurement", "-", 1.0, ins.position_scale_u_rel,
                 source="[instruments] position_scale_u_rel"),
        Quantity("bore_diameter", "bore diameter", "m", record.bore_diameter_m, ins.bore_diameter_u_m,
                 source="[instruments] bore_diameter_u_m"),
        Quantity("t_start", "time stamp of the start trigger", "s", readings.t_start_s, ins.trigger_jitter_s, res_t,
                 kind="random", source="[instruments] trigger_jitter_s, counter_resolution_s"),
        Quantity("t_end", "time stamp of the end trigger", "s", readings.t_end_s, ins.trigger_jitter_s, res_t,
                 kind="random", source="[instruments] trigger_jitter_s, counter_resolution_s"),
        Quantity("time_base", "relative error of the counter's time base", "-", 0.0, ins.time_base_u_rel,
                 source="[instruments] time_base_u_rel"),
        Quantity("pulses_per_m3", "K-factor of the meter", "1/m3", meter_pulses_per_m3,
                 ins.pulses_per_m3_u_rel * meter_pulses_per_m3, source="[instruments] pulses_per_m3_u_rel"),
    ]
    if corrections.pulse_timing:
        q += [Quantity("pulse_first", "time stamp of the first pulse after the start", "s", readings.first_pulse_s,
                       half_width=res_t, kind="random", source="[instruments] counter_resolution_s"),
              Quantity("pulse_last", "time stamp of the first pulse after the end", "s", readings.last_pulse_s,
                       half_width=res_t, kind="random", source="[instruments] counter_resolution_s")]
    else:
        q.append(Quantity("pulse_count", "pulses counted between the triggers", "-", pulses_in_window,
                          triangular_half_width=1.0, kind="random",
                          source="unknown rotor phase at both triggers (±1 pulse, triangular)"))
    if corrections.density:
        p_rel, p_noise, t_u, t_noise = ins.pressure_u_rel, ins.pressure_noise_rel, ins.temperature_u_k, \
            ins.temperature_noise_k
        n = readings.n_window_samples
        n = max(n, 1) if isinstance(n, (int, float)) else n
        n_text = str(n) if isinstance(n, (int, float)) else "n"
        pm, pcs, pce = readings.meter_pressure_mean_pa, readings.cylinder_pressure_start_pa, \
            readings.cylinder_pressure_end_pa
        q += [
            Quantity("meter_pressure_mean", "meter pressure, mean over the window", "Pa", pm,
                     p_noise * pm / _sqrt(n), kind="random",
                     source=f"[instruments] pressure_noise_rel / sqrt({n_text})"),
            Quantity("meter_pressure_offset", "calibration error of the meter's pressure sensor", "Pa", 0.0, p_rel * pm,
                     source="[instruments] pressure_u_rel"),
            Quantity("meter_temperature_mean", "meter temperature, mean over the window", "K",
                     readings.meter_temperature_mean_k, t_noise / _sqrt(n), kind="random",
                     source=f"[instruments] temperature_noise_k / sqrt({n_text})"),
            Quantity("meter_temperature_offset", "calibration error of the meter's temperature sensor", "K", 0.0, t_u,
                     source="[instruments] temperature_u_k"),
            Quantity("cylinder_pressure_start", "cylinder pressure at the start trigger", "Pa", pcs, p_noise * pcs,
                     kind="random", source="[instruments] pressure_noise_rel"),
            Quantity("cylinder_pressure_end", "cylinder pressure at the end trigger", "Pa", pce, p_noise * pce,
                     kind="random", source="[instruments] pressure_noise_rel"),
            Quantity("cylinder_pressure_offset", "calibration error of the cylinder's pressure sensor", "Pa", 0.0,
                     p_rel * pcs, source="[instruments] pressure_u_rel"),
            Quantity("cylinder_temperature_start", "cylinder temperature at the start trigger", "K",
                     readings.cylinder_temperature_start_k, t_noise, kind="random",
                     source="[instruments] temperature_noise_k"),
            Quantity("cylinder_temperature_end", "cylinder temperature at the end trigger", "K",
                     readings.cylinder_temperature_end_k, t_noise, kind="random",
                     source="[instruments] temperature_noise_k"),
            Quantity("cylinder_temperature_offset", "calibration error of the cylinder's temperature sensor", "K", 0.0,
                     t_u, source="[instruments] temperature_u_k"),
        ]
        if corrections.stored_mass:
            stored = record.pipe_volume_m3 + record.bore_area_m2 * record.dead_length_m
            pms, pme = readings.meter_pressure_start_pa, readings.meter_pressure_end_pa
            q += [
                Quantity("meter_pressure_start", "meter pressure at the start trigger", "Pa", pms, p_noise * pms,
                         kind="random", source="[instruments] pressure_noise_rel"),
                Quantity("meter_pressure_end", "meter pressure at the end trigger", "Pa", pme, p_noise * pme,
                         kind="random", source="[instruments] pressure_noise_rel"),
                Quantity("meter_temperature_start", "meter temperature at the start trigger", "K",
                         readings.meter_temperature_start_k, t_noise, kind="random",
                         source="[instruments] temperature_noise_k"),
                Quantity("meter_temperature_end", "meter temperature at the end trigger", "K",
                         readings.meter_temperature_end_k, t_noise, kind="random",
                         source="[instruments] temperature_noise_k"),
                Quantity("stored_volume", "gas volume of feed pipe and inlet chamber", "m3", stored,
                         ins.stored_volume_u_rel * stored, source="[instruments] stored_volume_u_rel"),
            ]
    lk = record.leakage
    lu, ls = instruments.leakage_u, instruments.leakage_u_source
    noise_u = leak_noise_u
    if corrections.leakage == "dp":
        q += [
            Quantity("dp_offset", "zero error of the Δp sensor", "Pa", 0.0, ins.dp_u_pa,
                     source="[instruments] dp_u_pa"),
            Quantity("leak_a", "leakage coefficient a of eq. 4", "m3/(s Pa^0.5)", lk["a"], lu["a"], source=ls["a"]),
            Quantity("leak_b", "leakage coefficient b of eq. 4", "m3/s", lk["b"], lu["b"], source=ls["b"]),
            Quantity("leak_volume_noise", "leak volume: noise of the Δp samples", "m3", 0.0, noise_u, kind="random",
                     source="[instruments] dp_noise_pa over the window's samples"),
        ]
    elif corrections.leakage == "sensor":
        q += [
            Quantity("flow_sensor_offset", "zero error of the flow sensor in the piston", "m/s", 0.0,
                     ins.flow_sensor_u_m_per_s, source="[instruments] flow_sensor_u_m_per_s"),
            Quantity("leak_c", "leakage coefficient c of eq. 5", "m s", lk["c"], lu["c"], source=ls["c"]),
            Quantity("leak_d", "leakage coefficient d of eq. 5", "m2", lk["d"], lu["d"], source=ls["d"]),
            Quantity("leak_volume_noise", "leak volume: noise of the flow-sensor samples", "m3", 0.0, noise_u,
                     kind="random", source="[instruments] flow_sensor_noise_m_per_s over the window's samples"),
        ]
    return q


@dataclass(frozen=True)
class BudgetRow:
    """One row of the GUM table."""

    quantity: str
    label: str
    unit: str
    value: float
    u: float
    distribution: str
    sensitivity: float
    contribution: float
    share: float
    kind: str
    source: str

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return dict(self.__dict__)


@dataclass(frozen=True)
class GumBudget:
    """The law of propagation of uncertainty applied to the data reduction.

    Attributes
    ----------
    f : the estimate of the meter's error.
    u_f : combined standard uncertainty.
    coverage_factor, U_f_95 : k and the expanded uncertainty k u_f.
    rows : the budget, largest contribution first.
    u_random : the part of u_f from quantities that change from run to run: the spread
        repeated runs should show.
    u_systematic : the part from quantities that are the same in every run.
    """

    f: float
    u_f: float
    coverage_factor: float
    U_f_95: float
    rows: tuple[BudgetRow, ...]
    u_random: float
    u_systematic: float

    def largest(self, n: int = 3) -> tuple[BudgetRow, ...]:
        """The ``n`` largest contributions."""
        return self.rows[:n]


def gum_budget(fun: ReductionFunction, quantities: Sequence[Quantity]) -> GumBudget:
    """GUM budget of f (JCGM 100 §5.1) with sensitivities by algorithmic differentiation."""
    _check_names(fun, quantities)
    x0 = np.array([q.value for q in quantities])
    f0 = fun.f(x0)
    c = fun.sensitivities(x0)
    u = np.array([q.u for q in quantities])
    contrib = np.abs(c) * u
    u_f = float(math.sqrt(np.sum(contrib ** 2)))
    share = contrib ** 2 / u_f ** 2 if u_f > 0 else np.zeros_like(contrib)
    rows = [BudgetRow(quantity=q.name, label=q.label, unit=q.unit, value=q.value, u=q.u, distribution=q.distribution,
                      sensitivity=float(ci), contribution=float(di), share=float(si), kind=q.kind, source=q.source)
            for q, ci, di, si in zip(quantities, c, contrib, share, strict=True)]
    rows.sort(key=lambda r: -r.contribution)
    rand = math.sqrt(sum(r.contribution ** 2 for r in rows if r.kind == "random"))
    syst = math.sqrt(sum(r.contribution ** 2 for r in rows if r.kind != "random"))
    return GumBudget(f=f0, u_f=u_f, coverage_factor=COVERAGE_FACTOR, U_f_95=COVERAGE_FACTOR * u_f, rows=tuple(rows),
                     u_random=rand, u_systematic=syst)


def gum_variance_expression(q: dict, u: dict, data: ReductionData, corrections: Corrections, leak=None):
    """f and u(f)^2 of the GUM as CasADi expressions: the differentiable form of the budget.

    ``q`` maps every quantity name to a CasADi scalar (an SX or MX symbol, or an expression of
    an optimiser's variables) and ``u`` maps names to their standard uncertainties (numbers or
    expressions). The sensitivities are the exact derivatives of :func:`reduce` with respect
    to ``q``, so the returned u(f)^2 = sum_i (df/dq_i u_i)^2 can itself be differentiated,
    e.g. by an optimiser that minimises u(f) over a profile whose window edges, positions and
    Δp samples are its variables. ``leak`` replaces the leak volume's sum over the samples as
    in :func:`~fcopt.calibration.reduction.reduce` (an optimiser integrates it instead).
    """
    from fcopt.calibration.reduction import leak_volume_m3, reduce

    names = list(q)
    # differentiate with respect to symbols standing for the quantities, then substitute
    # their expressions: the sensitivities are then those of the data reduction itself
    # whatever the quantities are expressions of
    sym = ca.MX.sym("q", len(names)) if any(isinstance(q[n], ca.MX) for n in names) else ca.SX.sym("q", len(names))
    qs = {n: sym[i] for i, n in enumerate(names)}
    f = reduce(qs, data, corrections, leak or leak_volume_m3)["f"]
    grad = ca.jacobian(f, sym)
    kind = type(sym)
    values = kind(ca.vertcat(*[q[n] for n in names]))
    f, grad = ca.substitute([kind(f), grad], [sym], [values])
    return f, ca.sumsqr(grad * ca.horzcat(*[u.get(n, 0.0) for n in names]))


def _check_names(fun: ReductionFunction, quantities: Sequence[Quantity]) -> None:
    names = tuple(q.name for q in quantities)
    if names != fun.names:
        raise InputError(f"budget: quantities {names} do not match the data reduction's inputs {fun.names}")


@dataclass(frozen=True)
class MonteCarloResult:
    """Propagation of distributions (JCGM 101).

    Attributes
    ----------
    draws : number of evaluations of the data reduction.
    mean, u_f : mean and standard deviation of f over the draws.
    interval_95 : probabilistically symmetric 95 % coverage interval (JCGM 101 §7.7).
    shortest_95 : shortest 95 % coverage interval (JCGM 101 §7.7.2).
    converged : the adaptive procedure (JCGM 101 §7.9) reached its numerical tolerance.
    numerical_tolerance : the tolerance delta of u_f (half a unit of its second significant digit).
    batches : batches of ``batch_size`` draws.
    seed : seed of the draws.
    """

    draws: int
    mean: float
    u_f: float
    interval_95: tuple[float, float]
    shortest_95: tuple[float, float]
    converged: bool
    numerical_tolerance: float
    batches: int
    batch_size: int
    seed: int
    values: np.ndarray = field(repr=False, default=None)

    def to_dict(self) -> dict:
        """JSON-safe form (without the draws)."""
        return {"draws": self.draws, "mean": self.mean, "u_f": self.u_f, "interval_95": list(self.interval_95),
                "shortest_95": list(self.shortest_95), "converged": self.converged,
                "numerical_tolerance": self.numerical_tolerance, "batches": self.batches,
                "batch_size": self.batch_size, "seed": self.seed}


def _interval(values: np.ndarray, p: float = 0.95) -> tuple[tuple[float, float], tuple[float, float]]:
    y = np.sort(values)
    m = y.size
    q = int(p * m + 0.5)
    r = int(0.5 * (m - q) + 0.5)            # JCGM 101 §7.7.1 (1-based r)
    symmetric = (float(y[max(r - 1, 0)]), float(y[min(r + q - 1, m - 1)]))
    widths = y[q - 1:] - y[:m - q + 1]      # JCGM 101 §7.7.2
    k = int(np.argmin(widths))
    shortest = (float(y[k]), float(y[k + q - 1]))
    return symmetric, shortest


def _tolerance(u: float, digits: int = 2) -> float:
    """Numerical tolerance delta of a standard uncertainty with ``digits`` significant digits (JCGM 101 §7.9.2)."""
    if u <= 0 or not math.isfinite(u):
        return 0.0
    exponent = math.floor(math.log10(u)) - (digits - 1)
    return 0.5 * 10.0 ** exponent


def monte_carlo(fun: ReductionFunction, quantities: Sequence[Quantity], *, seed: int = 0, batch_size: int = 10000,
                max_draws: int = 200000, significant_digits: int = 2) -> MonteCarloResult:
    """Monte Carlo propagation (JCGM 101) of the quantities' distributions through f.

    Batches of ``batch_size`` draws (>= 10^4, JCGM 101 §7.9.4 with p = 0.95) are added until
    twice the standard deviation of the batch estimates of the mean, u_f and both interval
    endpoints is below the numerical tolerance of u_f (JCGM 101 §7.9.4), or ``max_draws``.
    """
    if batch_size < 10000:
        raise InputError(f"monte_carlo: batch_size must be >= 10000 (JCGM 101 §7.9.4), got {batch_size}")
    _check_names(fun, quantities)
    rng = np.random.default_rng(seed)
    batches: list[np.ndarray] = []
    stats = []
    converged = False
    delta = 0.0
    while sum(b.size for b in batches) < max_draws:
        X = np.column_stack([q.draw(rng, batch_size) for q in quantities])
        y = fun.f_many(X)
        batches.append(y)
        sym, _ = _interval(y)
        stats.append((float(np.mean(y)), float(np.std(y, ddof=1)), sym[0], sym[1]))
        if len(batches) < 2:
            continue
        s = np.std(np.array(stats), axis=0, ddof=1) / math.sqrt(len(stats))
        delta = _tolerance(float(np.std(np.concatenate(batches), ddof=1)), significant_digits)
        if np.all(2.0 * s <= delta):
            converged = True
            break
    values = np.concatenate(batches)
    sym, short = _interval(values)
    u = float(np.std(values, ddof=1))
    return MonteCarloResult(draws=int(values.size), mean=float(np.mean(values)), u_f=u, interval_95=sym,
                            shortest_95=short, converged=converged,
                            numerical_tolerance=_tolerance(u, significant_digits),
                            batches=len(batches), batch_size=batch_size, seed=seed, values=values)


@dataclass(frozen=True)
class BudgetComparison:
    """GUM against Monte Carlo.

    Attributes
    ----------
    agree : u agrees within ``tolerance`` and so do both ends of the 95 % intervals
        (f ± 1.96 u of the GUM against the Monte Carlo interval), relative to u.
    u_ratio : u(MC) / u(GUM).
    endpoint_differences : |GUM end - MC end| at the low and high end, in units of u(GUM).
    jcgm101_validated : the endpoint differences are within the Monte Carlo's numerical
        tolerance (JCGM 101 §8.2), a stricter test than ``agree``.
    use : "GUM" or "Monte Carlo".
    reason : why they differ (empty when they agree).
    nonlinear : quantities over whose uncertainty f is not linear (departure from the
        linearisation above 0.05 u(f) within ±2u of the quantity), with that departure in u(f).
    """

    agree: bool
    tolerance: float
    u_ratio: float
    endpoint_differences: tuple[float, float]
    jcgm101_validated: bool
    use: str
    reason: str
    nonlinear: tuple[tuple[str, float], ...]

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return {"agree": self.agree, "tolerance": self.tolerance, "u_ratio": self.u_ratio,
                "endpoint_differences_in_u": list(self.endpoint_differences),
                "jcgm101_validated": self.jcgm101_validated, "use": self.use, "reason": self.reason,
                "nonlinear": [{"quantity": n, "departure_in_u_f": v} for n, v in self.nonlinear]}


def nonlinearity(fun: ReductionFunction, quantities: Sequence[Quantity], u_f: float,
                 spread: float = 2.0) -> list[tuple[str, float]]:
    """How far f departs from its linearisation over +- ``spread`` u of each quantity.

    For each quantity, the largest |f(x0 + t e_i) - f(x0) - c_i t| at t = +-spread u_i and
    +-spread u_i / 2, in units of u(f) (the GUM's). Sorted, largest first.
    """
    x0 = np.array([q.value for q in quantities])
    f0 = fun.f(x0)
    c = fun.sensitivities(x0)
    rows = []
    for i, q in enumerate(quantities):
        if q.u <= 0:
            continue
        steps = spread * q.u * np.array([-1.0, -0.5, 0.5, 1.0])
        X = np.tile(x0, (steps.size, 1))
        X[:, i] += steps
        dev = np.abs(fun.f_many(X) - f0 - c[i] * steps)
        rows.append((q.name, float(np.max(dev) / u_f) if u_f > 0 else float("inf")))
    rows.sort(key=lambda r: -r[1])
    return rows


def compare_budgets(gum: GumBudget, mc: MonteCarloResult, fun: ReductionFunction, quantities: Sequence[Quantity],
                    tolerance: float = 0.10) -> BudgetComparison:
    """Compare the GUM and the Monte Carlo result; explain a disagreement."""
    u = gum.u_f
    if u <= 0:
        same = mc.u_f <= 0
        return BudgetComparison(agree=same, tolerance=tolerance, u_ratio=float("nan"), endpoint_differences=(0.0, 0.0),
                                jcgm101_validated=same, use="GUM", reason="" if same else "u(GUM) is zero",
                                nonlinear=())
    z = 1.959963984540054
    d_low = abs((gum.f - z * u) - mc.interval_95[0])
    d_high = abs((gum.f + z * u) - mc.interval_95[1])
    ratio = mc.u_f / u
    agree = abs(ratio - 1.0) <= tolerance and max(d_low, d_high) <= tolerance * u
    validated = max(d_low, d_high) <= mc.numerical_tolerance
    nonlin = tuple((n, v) for n, v in nonlinearity(fun, quantities, u) if v > 0.05)
    if agree:
        return BudgetComparison(agree=True, tolerance=tolerance, u_ratio=ratio, endpoint_differences=(d_low / u,
                                d_high / u), jcgm101_validated=validated, use="GUM", reason="", nonlinear=nonlin)
    reasons = []
    if nonlin:
        names = ", ".join(f"{n} ({v:.2f} u(f))" for n, v in nonlin[:3])
        reasons.append(f"the data reduction is not linear over the uncertainty of {names} (largest departure from "
                       f"the linearisation within ±2u of the quantity), so the first-order GUM law misses part of "
                       f"their effect")
    top = gum.rows[0] if gum.rows else None
    if top is not None and top.share > 0.5 and top.distribution in ("rectangular", "triangular"):
        reasons.append(f"{top.quantity} ({top.distribution}) carries {100 * top.share:.0f} % of the variance, so f is "
                       f"not Gaussian and f ± 1.96u is not its 95 % interval")
    if not reasons:
        reasons.append("the distribution of f is not Gaussian (see the Monte Carlo interval)")
    return BudgetComparison(agree=False, tolerance=tolerance, u_ratio=ratio,
                            endpoint_differences=(d_low / u, d_high / u),
                            jcgm101_validated=validated, use="Monte Carlo",
                            reason="; ".join(reasons) + "; use the Monte Carlo result (JCGM 101 §5.7: it makes no "
                                                        "linearisation and no Gaussian assumption)",
                            nonlinear=nonlin)

