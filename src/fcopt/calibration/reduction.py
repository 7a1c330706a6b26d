"""The data reduction of a Flow Comparator calibration: readings in, the meter's error f out.

The paper's chain (S. Singh, G. Schmitz, B. Mickan, Proc. 13th International Modelica
Conference, 2019, doi:10.3384/ecp19157671):

* eq. (1): the prover's flow V_FC / Δ_FC t with V_FC = A Δs, A the bore's cross-section;
* eq. (3): the meter's flow from its pulses, V_TM Δ_FC t / Δ_TM t, i.e. N pulse intervals over
  the time from the first pulse after the start to the first after the end;
* eq. (4) or (5): the leakage past the piston, from the Δp sensor or the flow sensor in the
  piston, integrated over the window;
* the conversion of the prover's volume to the meter's conditions by a mass balance between
  the meter and the piston: mass through the meter = gas swept by the piston + leakage +
  change of the gas stored in the feed pipe and volume 1 (densities from the p and T
  sensors);
* eq. (2): f = (V_TM^c - V_FC^c) / V_FC^c.

:func:`reduce` is written once on scalar quantities that may be Python floats or CasADi
symbols, so the same expressions give the value of f, its exact sensitivity coefficients
(algorithmic differentiation), the Monte Carlo evaluations and, later, a differentiable
uncertainty in an optimisation. The Δp (or flow-sensor) samples enter as numeric data through
the leakage law of :mod:`fcopt.components.leakage`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from fcopt.components import leakage as leakage_laws
from fcopt.errors import InputError
from fcopt.media import get_medium

LEAKAGE_CORRECTIONS = ("dp", "sensor", "none")


@dataclass(frozen=True)
class Corrections:
    """Which corrections the data reduction applies.

    Attributes
    ----------
    pulse_timing : eq. (3) (pulse intervals over their own time span) instead of pulses
        counted in the window over the window's time.
    leakage : "dp" (eq. 4 from the Δp sensor), "sensor" (eq. 5 from the flow sensor in the
        piston) or "none".
    density : convert the prover's volume to the meter's conditions (p and T sensors).
    stored_mass : include the change of the gas stored between meter and piston (needs
        ``density``).
    """

    pulse_timing: bool = True
    leakage: str = "dp"
    density: bool = True
    stored_mass: bool = True

    def __post_init__(self):
        if self.leakage not in LEAKAGE_CORRECTIONS:
            raise InputError(f"--leakage {self.leakage!r}: expected one of {', '.join(LEAKAGE_CORRECTIONS)}")

    def describe(self) -> str:
        """One line for reports."""
        parts = ["eq. 3" if self.pulse_timing else "pulses counted in the window (no eq. 3)",
                 {"dp": "leakage by eq. 4 (Δp sensor)", "sensor": "leakage by eq. 5 (flow sensor)",
                  "none": "no leakage correction"}[self.leakage],
                 "density correction" if self.density else "no density correction"]
        if self.density:
            parts.append("stored gas" if self.stored_mass else "no stored-gas correction")
        return ", ".join(parts)

    def to_dict(self) -> dict:
        """JSON-safe form."""
        return {"pulse_timing": self.pulse_timing, "leakage": self.leakage, "density": self.density,
                "stored_mass": self.stored_mass and self.density}


@dataclass(frozen=True)
class ReductionData:
    """Numbers of a run that are not uncertain quantities of the budget.

    Attributes
    ----------
    pulse_intervals : pulse intervals between the first pulse after the start and the first
        after the end (eq. 3).
    pulses_in_window : pulses counted between the triggers (without eq. 3).
    dp_pa, flow_sensor_m_per_s, weights_s : sensor samples with nonzero weight in the window
        and their trapezoidal weights.
    dp_width_pa : smoothing width of eq. (4) (the plant's, so that the law is the same).
    pipe_fraction : feed-pipe share of the stored volume (the rest is the inlet's dead volume).
    medium : gas model name.
    rho_guess_meter, rho_guess_cylinder : densities near the readings (Newton starts).
    """

    pulse_intervals: int
    pulses_in_window: int
    dp_pa: np.ndarray
    flow_sensor_m_per_s: np.ndarray
    weights_s: np.ndarray
    dp_width_pa: float
    pipe_fraction: float
    medium: str
    rho_guess_meter: float
    rho_guess_cylinder: float


class _Density:
    """rho(p, T) of a medium for floats and CasADi symbols: Newton steps on p(rho, T).

    Four steps from a density near the readings converge to machine precision for the
    changes an uncertainty evaluation makes (quadratic convergence from ~1e-3).
    """

    def __init__(self, medium_name: str, newton_steps: int = 4):
        self.medium = get_medium(medium_name)
        r, t = ca.SX.sym("r"), ca.SX.sym("t")
        p = self.medium.pressure_pa(r, t)
        self._fun = ca.Function("p_of_rho", [r, t], [p, ca.jacobian(p, r)])
        self.steps = newton_steps

    def __call__(self, p_pa, T_k, rho_guess: float):
        rho = rho_guess
        for _ in range(self.steps):
            pr, dpdr = self._fun(rho, T_k)
            rho = rho - (pr - p_pa) / dpdr
        return rho


_DENSITIES: dict[str, _Density] = {}


def density(medium_name: str, p_pa, T_k, rho_guess: float):
    """Gas density at (p, T) by the medium's equation of state (floats or CasADi symbols)."""
    if medium_name not in _DENSITIES:
        _DENSITIES[medium_name] = _Density(medium_name)
    return _DENSITIES[medium_name](p_pa, T_k, rho_guess)


#: Quantities of each leakage correction: (offset of the sensor, coefficients of the law).
LEAKAGE_QUANTITIES = {"dp": ("dp_offset", ("leak_a", "leak_b")), "sensor": ("flow_sensor_offset", ("leak_c", "leak_d"))}


def _leak_rate(kind: str, reading, coefficients, data: ReductionData):
    """Leakage volume flow by eq. (4) (``kind = "dp"``) or eq. (5) (``"sensor"``) at a reading."""
    if kind == "dp":
        return leakage_laws.leak_volume_flow_sqrt_law(reading, coefficients[0], coefficients[1], data.dp_width_pa)
    # eq. (5) is written for forward leakage; a backward leak reads the sensor backwards
    return ca.sign(reading) * leakage_laws.leak_volume_flow_from_sensor(ca.fabs(reading), coefficients[0],
                                                                         coefficients[1])


def _leak_samples(kind: str, data: ReductionData) -> np.ndarray:
    return data.dp_pa if kind == "dp" else data.flow_sensor_m_per_s


def leak_volume_m3(data: ReductionData, corrections: Corrections, q: Mapping):
    """Leakage volume past the piston over the window by eq. (4) or (5) (at the gap's state).

    The samples' trapezoidal sum of the law at every reading plus the sensor's offset.
    """
    if corrections.leakage == "none":
        return 0.0
    offset, coefs = LEAKAGE_QUANTITIES[corrections.leakage]
    readings = ca.DM(_leak_samples(corrections.leakage, data)) + q[offset]
    rate = _leak_rate(corrections.leakage, readings, [q[c] for c in coefs], data)
    return ca.dot(ca.DM(data.weights_s), rate) + q["leak_volume_noise"]


class TabulatedLeakVolume:
    """:func:`leak_volume_m3` with its dependence on the sensor offset tabulated.

    Eq. (4) and (5) are linear in their coefficients, so the leak volume is
    ``sum_j coef_j S_j(offset)`` with ``S_j`` the law's sum over the samples for unit
    coefficient j. Each ``S_j`` is a smooth function of one variable; a cubic B-spline through
    ``nodes`` values on ``offset_center +- half_width`` replaces the sum over all samples,
    which makes a Monte Carlo evaluation cost a few operations instead of one law per
    sample. The linearity is checked when the table is built.
    """

    def __init__(self, data: ReductionData, corrections: Corrections, offset_center: float, half_width: float,
                 nodes: int = 801):
        if corrections.leakage == "none":
            raise InputError("TabulatedLeakVolume: no leakage correction to tabulate")
        if not half_width > 0:
            raise InputError("TabulatedLeakVolume: half_width must be > 0")
        self.kind = corrections.leakage
        self.offset_name, self.coef_names = LEAKAGE_QUANTITIES[self.kind]
        samples = _leak_samples(self.kind, data)
        w = ca.DM(data.weights_s)
        d = ca.SX.sym("d")
        units = []
        for j in range(len(self.coef_names)):
            coefs = [1.0 if k == j else 0.0 for k in range(len(self.coef_names))]
            units.append(ca.dot(w, _leak_rate(self.kind, ca.DM(samples) + d, coefs, data)))
        sums = ca.Function("leak_unit_sums", [d], units)
        self.grid = np.linspace(offset_center - half_width, offset_center + half_width, nodes)
        table = [np.asarray(v).ravel() for v in sums.map(nodes)(self.grid.reshape(1, -1))]
        self.splines = [ca.interpolant(f"leak_sum_{j}", "bspline", [self.grid], tab) for j, tab in enumerate(table)]
        # linearity in the coefficients, checked at the table's centre for arbitrary coefficients
        c = ca.SX.sym("c", len(self.coef_names))
        full = ca.Function("leak_sum", [d, c], [ca.dot(w, _leak_rate(self.kind, ca.DM(samples) + d,
                                                                      [c[k] for k in range(c.numel())], data))])
        test = np.array([0.7, 1.3])
        unit_values = np.array([float(v) for v in sums(offset_center)])
        reference = float(full(offset_center, test))
        if abs(float(test @ unit_values) - reference) > 1e-9 * abs(reference) + 1e-300:
            raise InputError(f"TabulatedLeakVolume: the {self.kind} leakage law is not linear in its coefficients")

    def __call__(self, data: ReductionData, corrections: Corrections, q: Mapping):
        offset = q[self.offset_name]
        total = 0.0
        for name, spline in zip(self.coef_names, self.splines, strict=True):
            total = total + q[name] * spline(offset)
        return total + q["leak_volume_noise"]


def reduce(q: Mapping, data: ReductionData, corrections: Corrections, leak=leak_volume_m3) -> dict:
    """The data reduction on quantities ``q`` (floats or CasADi scalars), see the module docstring.

    ``q`` maps the names of :func:`fcopt.calibration.budget.budget_quantities` to values;
    ``leak(data, corrections, q)`` is the leak volume over the window (default
    :func:`leak_volume_m3`). Returns the meter's error ``f`` and the intermediate results
    (volumes in m3, flows in m3/s, densities in kg/m3, times in s).
    """
    area = math.pi / 4.0 * q["bore_diameter"] ** 2
    scale = q["position_scale"]
    swept_volume = area * scale * (q["s_end"] - q["s_start"])               # eq. 1: V_FC = A Δs
    time_factor = 1.0 + q["time_base"]
    prover_time = (q["t_end"] - q["t_start"]) * time_factor                 # Δ_FC t
    if corrections.pulse_timing:
        meter_time = (q["pulse_last"] - q["pulse_first"]) * time_factor     # Δ_TM t
        meter_volume = data.pulse_intervals / q["pulses_per_m3"]
        meter_flow = meter_volume / meter_time                              # eq. 3
    else:
        meter_time = prover_time
        meter_volume = q["pulse_count"] / q["pulses_per_m3"]
        meter_flow = meter_volume / prover_time
    leak = leak(data, corrections, q)
    out = {"swept_volume_m3": swept_volume, "prover_time_s": prover_time, "meter_time_s": meter_time,
           "meter_volume_m3": meter_volume, "meter_flow_m3_per_s": meter_flow, "leak_volume_m3": leak}
    if corrections.density:
        med = data.medium
        rho_m = density(med, q["meter_pressure_mean"] + q["meter_pressure_offset"],
                        q["meter_temperature_mean"] + q["meter_temperature_offset"], data.rho_guess_meter)
        rho_cs = density(med, q["cylinder_pressure_start"] + q["cylinder_pressure_offset"],
                         q["cylinder_temperature_start"] + q["cylinder_temperature_offset"], data.rho_guess_cylinder)
        rho_ce = density(med, q["cylinder_pressure_end"] + q["cylinder_pressure_offset"],
                         q["cylinder_temperature_end"] + q["cylinder_temperature_offset"], data.rho_guess_cylinder)
        rho_c = 0.5 * (rho_cs + rho_ce)
        leak_mass = rho_c * leak
        if corrections.stored_mass:
            rho_ms = density(med, q["meter_pressure_start"] + q["meter_pressure_offset"],
                             q["meter_temperature_start"] + q["meter_temperature_offset"], data.rho_guess_meter)
            rho_me = density(med, q["meter_pressure_end"] + q["meter_pressure_offset"],
                             q["meter_temperature_end"] + q["meter_temperature_offset"], data.rho_guess_meter)
            pipe = data.pipe_fraction * q["stored_volume"]
            inlet = (1.0 - data.pipe_fraction) * q["stored_volume"] + area * scale * q["s_start"]
            # M_up = M_pipe + rho_1 V_1 exactly: Δ(rho_1 V_1) = rho_1,end V_FC + V_1,start Δrho_1; the
            # pipe's mean density is taken as the mean of its ends' (meter and cylinder)
            swept_mass = rho_ce * swept_volume
            stored_mass = inlet * (rho_ce - rho_cs) + pipe * 0.5 * ((rho_me - rho_ms) + (rho_ce - rho_cs))
        else:
            swept_mass = rho_c * swept_volume
            stored_mass = 0.0 * swept_mass
        prover_volume = (swept_mass + stored_mass + leak_mass) / rho_m     # V_FC^c at the meter's state
        out.update({"meter_density_kg_per_m3": rho_m, "cylinder_density_kg_per_m3": rho_c,
                    "swept_mass_kg": swept_mass, "stored_mass_kg": stored_mass, "leak_mass_kg": leak_mass})
    else:
        prover_volume = swept_volume + leak
    prover_flow = prover_volume / prover_time
    out["prover_volume_m3"] = prover_volume
    out["prover_flow_m3_per_s"] = prover_flow
    out["f"] = meter_flow / prover_flow - 1.0                               # eq. 2
    return out


def reduce_numeric(q: Mapping[str, float], data: ReductionData, corrections: Corrections) -> dict[str, float]:
    """:func:`reduce` evaluated on numbers (no tracing): the outputs as floats."""
    return {k: float(v) for k, v in reduce(q, data, corrections).items()}


#: Outputs of :func:`reduce` reported for every run (in this order), with units.
REPORTED_OUTPUTS: tuple[tuple[str, str], ...] = (
    ("f", "-"), ("meter_flow_m3_per_s", "m3/s"), ("prover_flow_m3_per_s", "m3/s"), ("swept_volume_m3", "m3"),
    ("prover_volume_m3", "m3"), ("meter_volume_m3", "m3"), ("prover_time_s", "s"), ("meter_time_s", "s"),
    ("leak_volume_m3", "m3"), ("meter_density_kg_per_m3", "kg/m3"), ("cylinder_density_kg_per_m3", "kg/m3"),
    ("swept_mass_kg", "kg"), ("stored_mass_kg", "kg"), ("leak_mass_kg", "kg"),
)


@dataclass(frozen=True)
class ReductionFunction:
    """:func:`reduce` as a CasADi Function of the quantity vector, with its Jacobian.

    Attributes
    ----------
    names : quantity names, in vector order.
    outputs : names of the outputs of ``function``.
    function : ``x -> [outputs...]``.
    gradient : ``x -> df/dx`` (row), by algorithmic differentiation.
    """

    names: tuple[str, ...]
    outputs: tuple[str, ...]
    function: ca.Function = field(repr=False)
    gradient: ca.Function = field(repr=False)
    f_only: ca.Function = field(repr=False)

    @classmethod
    def build(cls, names, data: ReductionData, corrections: Corrections, leak=leak_volume_m3) -> "ReductionFunction":
        """Trace :func:`reduce` once on CasADi symbols (``leak`` as in :func:`reduce`)."""
        names = tuple(names)
        x = ca.SX.sym("x", len(names))
        q = {n: x[i] for i, n in enumerate(names)}
        res = reduce(q, data, corrections, leak)
        outputs = tuple(n for n, _ in REPORTED_OUTPUTS if n in res)
        expr = [ca.SX(res[n]) if not isinstance(res[n], ca.SX) else res[n] for n in outputs]
        fun = ca.Function("calibration_reduction", [x], expr, ["x"], list(outputs))
        grad = ca.Function("calibration_gradient", [x], [ca.jacobian(res["f"], x)], ["x"], ["df_dx"])
        f_only = ca.Function("calibration_f", [x], [res["f"]], ["x"], ["f"])
        return cls(names=names, outputs=outputs, function=fun, gradient=grad, f_only=f_only)

    def evaluate(self, x) -> dict[str, float]:
        """All outputs at one quantity vector."""
        values = self.function(np.asarray(x, dtype=float))
        values = values if isinstance(values, (list, tuple)) else [values]
        return {n: float(v) for n, v in zip(self.outputs, values, strict=True)}

    def f(self, x) -> float:
        """f at one quantity vector."""
        return self.evaluate(x)["f"]

    def f_many(self, X: np.ndarray, chunk: int = 5000) -> np.ndarray:
        """f at many quantity vectors (rows of X), evaluated in mapped chunks."""
        X = np.asarray(X, dtype=float)
        out = np.empty(X.shape[0])
        for a in range(0, X.shape[0], chunk):
            block = X[a:a + chunk]
            out[a:a + block.shape[0]] = np.asarray(self.f_only.map(block.shape[0])(block.T)).ravel()
        return out

    def sensitivities(self, x) -> np.ndarray:
        """df/dx at one quantity vector (exact, by algorithmic differentiation)."""
        return np.asarray(self.gradient(np.asarray(x, dtype=float))).ravel()

