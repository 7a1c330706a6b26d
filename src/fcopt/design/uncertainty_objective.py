"""u(f), the calibration's standard uncertainty, as a function of a measuring window.

The budget of ``fcopt calibrate`` (:mod:`fcopt.calibration.budget`) reads a simulated record:
the trigger instants and positions, p and T at the triggers, the pulses, and the Δp (or
flow-sensor) samples that the leak correction of eq. (4) or (5) integrates. Here the same
quantities (:func:`~fcopt.calibration.budget.window_quantities`) and the same data reduction
(:func:`~fcopt.calibration.reduction.reduce`, through
:func:`~fcopt.calibration.budget.gum_variance_expression`) are evaluated on a window's
*figures*: its edge values and a few integrals over it. The figures may be numbers (from a
record, :meth:`UncertaintyBudget.figures_from_record`) or CasADi expressions of a collocation
problem's variables (edge states, durations, integral states), which makes u(f)^2 an exact,
differentiable objective.

What the figures replace, and why it is close (checked against the budget on the same record
in ``tests/test_design_uncertainty_objective.py``):

* the leak volume is linear in the law's coefficients, so the sum over the samples is
  ``sum_j c_j S_j`` with ``S_j`` the law for unit coefficient j integrated over the window;
  its derivative with respect to the sensor's zero is ``sum_j c_j S'_j`` with ``S'_j`` the
  integrated slope. The leak function below is exact in value and first derivatives at zero
  offset (the estimate the budget linearises at);
* the leak volume's noise term sigma sqrt(sum_k (w_k dL/dx_k)^2) over samples of spacing h is
  sigma sqrt(h ∫ (dL/dx)^2 dt) (trapezoidal weights are h inside the window);
* the window's p and T means are taken as the mean of the edge values, and the number of
  samples averaged as T / h (both enter only the small noise terms of the means);
* the pulses: N = K x the meter volume (not an integer), from the first pulse at the start
  trigger to the first at the end trigger (the phase the rotor happens to have is noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import Mapping

import casadi as ca
import numpy as np

from fcopt.calibration.budget import gum_variance_expression, window_quantities
from fcopt.calibration.instruments import Instruments
from fcopt.calibration.meter import TurbineMeter
from fcopt.calibration.record import CalibrationRecord, rig_constants, trapezoid_weights
from fcopt.calibration.reduction import LEAKAGE_QUANTITIES, Corrections, ReductionData, _leak_rate
from fcopt.media import get_medium
from fcopt.problem import Problem

#: Scale of the objective: the NLP minimises u(f)^2 / U_REF^2 (a budget is a few 1e-4). Measured
#: against the start's u(f)^2 as the scale (1 at the start): no better at 65 m3/h and worse at
#: 116 m3/h (IPOPT's path through this flat, sharp objective moves with the scaling).
U_REF = 1e-4

#: Plant outputs read at the window's edges, and the names of the start and end figures.
EDGE_OUTPUTS: dict[str, tuple[str, str]] = {
    "s_m": ("s_start_m", "s_end_m"),
    "meter_pressure_pa": ("meter_pressure_start_pa", "meter_pressure_end_pa"),
    "meter_temperature_k": ("meter_temperature_start_k", "meter_temperature_end_k"),
    "volume1_pressure_pa": ("cylinder_pressure_start_pa", "cylinder_pressure_end_pa"),
    "volume1_temperature_k": ("cylinder_temperature_start_k", "cylinder_temperature_end_k"),
}


@dataclass(frozen=True)
class WindowFigures:
    """What the budget needs of a measuring window (numbers or CasADi expressions).

    Attributes
    ----------
    t_start_s, t_end_s : trigger instants.
    edges : the values of :data:`EDGE_OUTPUTS` at both triggers, by figure name.
    meter_volume_m3 : gas volume through the meter over the window.
    integrals : the integrals of :attr:`UncertaintyBudget.integral_names` over the window.
    """

    t_start_s: object
    t_end_s: object
    edges: Mapping[str, object]
    meter_volume_m3: object
    integrals: Mapping[str, object]


class UncertaintyBudget:
    """The GUM budget of a problem's calibration on :class:`WindowFigures`.

    Parameters
    ----------
    problem : the problem (its ``[instruments]``, ``[turbine]``, geometry, leakage law and
        output step, the record's sample spacing).
    corrections : the corrections of the data reduction (default: all, eq. 4).
    instruments : the instruments (default: the problem's).
    """

    def __init__(self, problem: Problem, corrections: Corrections | None = None,
                 instruments: Instruments | None = None):
        self.problem = problem
        self.corrections = corrections or Corrections()
        self.instruments = instruments or Instruments.from_problem(problem)
        self.pulses_per_m3 = TurbineMeter.from_problem(problem).pulses_per_m3
        rig = rig_constants(problem)
        self.rig = SimpleNamespace(**rig, bore_area_m2=math.pi / 4.0 * rig["bore_diameter_m"] ** 2)
        self.sample_step_s = problem.simulation.output_step_s
        gas = problem.gas
        rho = get_medium(gas.medium).density_kg_per_m3(gas.inlet_pressure_pa, gas.inlet_temperature_k)
        stored = self.rig.pipe_volume_m3 + self.rig.bore_area_m2 * self.rig.dead_length_m
        self._data = ReductionData(pulse_intervals=0, pulses_in_window=0, dp_pa=np.zeros(0),
                                   flow_sensor_m_per_s=np.zeros(0), weights_s=np.zeros(0),
                                   dp_width_pa=float(rig["leakage"]["dp_width_pa"]),
                                   pipe_fraction=self.rig.pipe_volume_m3 / stored if stored > 0 else 0.0,
                                   medium=gas.medium, rho_guess_meter=rho, rho_guess_cylinder=rho)
        kind = self.corrections.leakage
        self.kind = kind
        if kind == "none":
            self.integral_names: tuple[str, ...] = ()
            self.reading_output = "dp_pa"
            self._integrand = None
            return
        self.offset_name, self.coef_names = LEAKAGE_QUANTITIES[kind]
        self.reading_output = "dp_pa" if kind == "dp" else "sensor_v_m_per_s"
        lk = rig["leakage"]
        self.coefficients = tuple(float(lk[n.removeprefix("leak_")]) for n in self.coef_names)
        #: the slope-square integral is of the law's slope over this coefficient (O(1) values)
        self.coef_ref = max((abs(c) for c in self.coefficients), default=0.0) or 1.0
        r = ca.SX.sym("reading")
        unit = []
        for j in range(len(self.coef_names)):
            unit.append(_leak_rate(kind, r, [1.0 if k == j else 0.0 for k in range(len(self.coef_names))],
                                   self._data))
        slopes = [ca.jacobian(e, r) for e in unit]
        slope = sum(c / self.coef_ref * s for c, s in zip(self.coefficients, slopes, strict=True))
        self.integral_names = (tuple(f"{n}_sum" for n in self.coef_names) + tuple(f"{n}_slope" for n in self.coef_names)
                               + ("leak_slope_square",))
        self._integrand = ca.Function("budget_integrands", [r], [ca.vertcat(*unit, *slopes, slope ** 2)])

    # -- integrands ---------------------------------------------------------------------------------
    def integrands(self, reading):
        """The integrands of :attr:`integral_names` at a sensor reading (expression or numbers)."""
        if self._integrand is None:
            return ca.DM.zeros(0, 1)
        return self._integrand(reading)

    def integrand_values(self, readings: np.ndarray) -> np.ndarray:
        """The integrands on an array of readings, shape (len(integral_names), n)."""
        readings = np.asarray(readings, dtype=float).ravel()
        if self._integrand is None:
            return np.zeros((0, readings.size))
        return np.asarray(self._integrand.map(readings.size)(readings.reshape(1, -1)))

    # -- the budget on window figures -----------------------------------------------------------
    def _leak(self, fig: WindowFigures):
        sums = [fig.integrals[f"{n}_sum"] for n in self.coef_names]
        slopes = [fig.integrals[f"{n}_slope"] for n in self.coef_names]

        def leak(data, corrections, q):
            # linear in the coefficients (exact) and in the sensor's zero (exact to first order
            # at the estimate 0, where the budget linearises)
            total = q["leak_volume_noise"]
            for name, s, ds in zip(self.coef_names, sums, slopes, strict=True):
                total = total + q[name] * (s + q[self.offset_name] * ds)
            return total

        return leak

    def quantities(self, fig: WindowFigures) -> list:
        """The budget's quantities (:func:`window_quantities`) on the figures."""
        e = fig.edges
        duration = fig.t_end_s - fig.t_start_s
        readings = SimpleNamespace(
            t_start_s=fig.t_start_s, t_end_s=fig.t_end_s, s_start_m=e["s_start_m"], s_end_m=e["s_end_m"],
            first_pulse_s=fig.t_start_s, last_pulse_s=fig.t_end_s,
            meter_pressure_start_pa=e["meter_pressure_start_pa"], meter_pressure_end_pa=e["meter_pressure_end_pa"],
            meter_temperature_start_k=e["meter_temperature_start_k"],
            meter_temperature_end_k=e["meter_temperature_end_k"],
            meter_pressure_mean_pa=0.5 * (e["meter_pressure_start_pa"] + e["meter_pressure_end_pa"]),
            meter_temperature_mean_k=0.5 * (e["meter_temperature_start_k"] + e["meter_temperature_end_k"]),
            n_window_samples=duration / self.sample_step_s,
            cylinder_pressure_start_pa=e["cylinder_pressure_start_pa"],
            cylinder_pressure_end_pa=e["cylinder_pressure_end_pa"],
            cylinder_temperature_start_k=e["cylinder_temperature_start_k"],
            cylinder_temperature_end_k=e["cylinder_temperature_end_k"])
        noise_u = 0.0
        if self.kind != "none":
            ins = self.instruments.section
            sigma = ins.dp_noise_pa if self.kind == "dp" else ins.flow_sensor_noise_m_per_s
            # an integral of a square; between an NLP's iterates the phase's difference of it can
            # dip below 0, where the square root has no value
            noise_u = sigma * self.coef_ref * _sqrt(self.sample_step_s * _positive(fig.integrals["leak_slope_square"]))
        return window_quantities(readings, self.rig, self.pulses_per_m3, self.instruments, self.corrections,
                                 pulses_in_window=self.pulses_per_m3 * fig.meter_volume_m3, leak_noise_u=noise_u)

    def variance(self, fig: WindowFigures):
        """f and u(f)^2 on the figures (CasADi expressions, or DM for numeric figures)."""
        quantities = self.quantities(fig)
        q = {qq.name: qq.value for qq in quantities}
        u = {qq.name: qq.u for qq in quantities}
        data = replace(self._data, pulse_intervals=self.pulses_per_m3 * fig.meter_volume_m3)
        return gum_variance_expression(q, u, data, self.corrections,
                                       leak=self._leak(fig) if self.kind != "none" else None)

    def u_f(self, fig: WindowFigures) -> float:
        """u(f) of numeric figures."""
        _, var = self.variance(fig)
        return math.sqrt(float(ca.evalf(var)))

    def contributions(self, fig: WindowFigures) -> dict[str, float]:
        """|c_i| u_i of every quantity on numeric figures (for reports), largest first."""
        quantities = self.quantities(fig)
        out = {}
        for i, qq in enumerate(quantities):
            only = {p.name: (p.u if k == i else 0.0) for k, p in enumerate(quantities)}
            data = replace(self._data, pulse_intervals=self.pulses_per_m3 * fig.meter_volume_m3)
            _, var = gum_variance_expression({p.name: p.value for p in quantities}, only, data, self.corrections,
                                             leak=self._leak(fig) if self.kind != "none" else None)
            out[qq.name] = math.sqrt(float(ca.evalf(var)))
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    # -- figures of a record -------------------------------------------------------------------------
    def figures_from_record(self, record: CalibrationRecord, start_s: float, end_s: float) -> WindowFigures:
        """The figures of ``record`` between ``start_s`` and ``end_s`` (trapezoidal integrals)."""
        w = trapezoid_weights(record.t_s, start_s, end_s)
        edges = {}
        for name, (a, b) in EDGE_OUTPUTS.items():
            edges[a], edges[b] = float(record.at(name, start_s)), float(record.at(name, end_s))
        values = self.integrand_values(record[self.reading_output])
        integrals = {n: float(w @ values[i]) for i, n in enumerate(self.integral_names)}
        return WindowFigures(t_start_s=float(start_s), t_end_s=float(end_s), edges=edges,
                             meter_volume_m3=record.integral("meter_flow_m3_per_h", start_s, end_s) / 3600.0,
                             integrals=integrals)


def _sqrt(x):
    return ca.sqrt(x) if isinstance(x, (ca.SX, ca.MX)) else math.sqrt(max(float(x), 0.0))


def _positive(x, floor: float = 1e-12):
    return ca.fmax(x, floor) if isinstance(x, (ca.SX, ca.MX)) else max(float(x), floor)
