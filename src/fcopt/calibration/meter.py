"""The turbine meter under calibration: its true curve, its rotor and its pulses.

The meter's truth is eq. (18) of the paper (``[turbine]``) read as the steady state of the
rotor law in :mod:`fcopt.components.turbine`: the rotor follows the simulated meter flow with
a time constant that falls as one over the mass flow, and it does not act back on the gas
(its pressure loss is part of the plant). Integrating its indication gives the indicated
volume, and the pulses are emitted each time that volume has grown by 1/K.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcopt.components import turbine
from fcopt.errors import InputError
from fcopt.problem import Problem


@dataclass(frozen=True)
class TurbineMeter:
    """Coefficients of one turbine meter.

    Attributes
    ----------
    a, b, coeff_a, coeff_b, max_flow_m3_per_h : eq. (18) (``[turbine]``). The ideal meter
        (indication = true flow) is a = 0, b = 1, coeff_a = coeff_b.
    kappa_s : inertia constant of the rotor law.
    pulses_per_m3 : K-factor of the pulse output.
    """

    a: float
    b: float
    coeff_a: float
    coeff_b: float
    max_flow_m3_per_h: float
    kappa_s: float
    pulses_per_m3: float

    @classmethod
    def from_problem(cls, problem: Problem) -> "TurbineMeter":
        """The meter of ``problem`` (``[turbine]``)."""
        t = problem.turbine
        kappa = turbine.turbine_rotor_inertia_constant_s(t.rotor_time_constant_s, t.rotor_reference_mass_flow_kg_per_s,
                                                         t.b, t.coeff_b, t.max_flow_m3_per_h)
        return cls(a=t.a, b=t.b, coeff_a=t.coeff_a, coeff_b=t.coeff_b, max_flow_m3_per_h=t.max_flow_m3_per_h,
                   kappa_s=kappa, pulses_per_m3=t.pulses_per_m3)

    @classmethod
    def with_constant_error(cls, error: float, *, time_constant_s: float = 1.0,
                            reference_mass_flow_kg_per_s: float = 0.04, coeff_b: float = 0.02,
                            max_flow_m3_per_h: float = 400.0, pulses_per_m3: float = 5000.0) -> "TurbineMeter":
        """A meter that reads ``(1 + error)`` times the true flow at every flow and density.

        Eq. (18) with a = 0, b = 1 and A = (1 + error) B; ``error = 0`` is the ideal meter.
        """
        kappa = turbine.turbine_rotor_inertia_constant_s(time_constant_s, reference_mass_flow_kg_per_s, 1.0,
                                                         coeff_b, max_flow_m3_per_h)
        return cls(a=0.0, b=1.0, coeff_a=(1.0 + error) * coeff_b, coeff_b=coeff_b,
                   max_flow_m3_per_h=max_flow_m3_per_h, kappa_s=kappa, pulses_per_m3=pulses_per_m3)

    def _args(self):
        return self.a, self.b, self.coeff_a, self.coeff_b, self.max_flow_m3_per_h

    def steady_indication_m3_per_h(self, flow_m3_per_h, density_kg_per_m3):
        """Indicated flow of the meter at a steady true flow (eq. 18)."""
        return turbine.turbine_indicated_flow_m3_per_h(flow_m3_per_h, density_kg_per_m3, *self._args())

    def error(self, flow_m3_per_h, density_kg_per_m3):
        """The meter's true relative deviation (v_i - v) / v at a steady flow (its curve)."""
        return turbine.turbine_error(flow_m3_per_h, density_kg_per_m3, *self._args())

    def time_constant_s(self, flow_m3_per_h, density_kg_per_m3):
        """Time constant of the rotor at a flow and density."""
        return turbine.turbine_rotor_time_constant_s(flow_m3_per_h, density_kg_per_m3, self.b, self.coeff_b,
                                                     self.max_flow_m3_per_h, self.kappa_s)

    def rate(self, vi_rel, flow_m3_per_h, density_kg_per_m3):
        """d v_i,rel / dt of the rotor law (1/s)."""
        return turbine.turbine_rotor_rate(vi_rel, flow_m3_per_h / self.max_flow_m3_per_h, density_kg_per_m3,
                                          *self._args(), self.kappa_s)


@dataclass(frozen=True)
class RotorResponse:
    """The rotor's indication along a record.

    Attributes
    ----------
    t_s : times (strictly increasing).
    indicated_flow_m3_per_h : the rotor's indication (its speed in flow units).
    indicated_volume_m3 : indicated volume since ``t_s[0]``.
    """

    t_s: np.ndarray
    indicated_flow_m3_per_h: np.ndarray
    indicated_volume_m3: np.ndarray


def rotor_response(meter: TurbineMeter, t_s, flow_m3_per_h, density_kg_per_m3) -> RotorResponse:
    """Integrate the rotor law on a sampled meter flow, from the steady indication at ``t_s[0]``.

    The law is linear in the indication, dv_i/dt = alpha(t) - beta(t) v_i, with alpha and beta
    from the component law (its value at v_i = 0 and its slope). Over each sample interval the
    flow and density are taken at the interval's midpoint (linear interpolation) and the
    linear equation is solved exactly, indication and its integral alike: second order in the
    sample spacing, and exact for a steady flow. Before the run starts the flow is taken as
    steady, so the rotor starts on the meter's curve.
    """
    t = np.asarray(t_s, dtype=float)
    q = np.asarray(flow_m3_per_h, dtype=float)
    rho = np.asarray(density_kg_per_m3, dtype=float)
    if t.ndim != 1 or t.size < 2 or q.shape != t.shape or rho.shape != t.shape:
        raise InputError("rotor_response: t_s, flow and density must be 1-D arrays of one length >= 2")
    h = np.diff(t)
    if np.any(h <= 0):
        raise InputError("rotor_response: t_s must increase strictly")
    q_mid = 0.5 * (q[1:] + q[:-1])
    rho_mid = 0.5 * (rho[1:] + rho[:-1])
    alpha = np.asarray(meter.rate(0.0, q_mid, rho_mid), dtype=float)
    beta = alpha - np.asarray(meter.rate(1.0, q_mid, rho_mid), dtype=float)
    g = alpha / beta
    decay = np.exp(-beta * h)
    # (1 - exp(-beta h)) / beta without cancellation for small beta h
    frac = np.where(beta * h > 1e-8, -np.expm1(-beta * h) / np.where(beta > 0, beta, 1.0), h)
    vi = np.empty(t.size)
    vol = np.zeros(t.size)
    vi[0] = float(meter.steady_indication_m3_per_h(q[0], rho[0])) / meter.max_flow_m3_per_h
    for k in range(h.size):
        vi[k + 1] = g[k] + (vi[k] - g[k]) * decay[k]
        vol[k + 1] = vol[k] + g[k] * h[k] + (vi[k] - g[k]) * frac[k]
    scale = meter.max_flow_m3_per_h
    return RotorResponse(t_s=t, indicated_flow_m3_per_h=vi * scale, indicated_volume_m3=vol * scale / 3600.0)


def pulse_times(response: RotorResponse, pulses_per_m3: float, phase: float) -> np.ndarray:
    """Exact times of the meter's pulses along a rotor response.

    The pulse count ``C(t) = K V_i(t) + phase`` (``phase`` in [0, 1): the rotor's angle at the
    first sample, in pulses) passes an integer at each pulse. Between samples V_i is the cubic
    Hermite interpolant of the volume with the indicated flow as its slope (fourth order), and
    each crossing is found by Newton's method from the linear estimate.
    """
    if not 0.0 <= phase < 1.0:
        raise InputError(f"pulse_times: phase must be in [0, 1), got {phase!r}")
    t = response.t_s
    h = np.diff(t)
    count = pulses_per_m3 * response.indicated_volume_m3 + phase
    slope = pulses_per_m3 * response.indicated_flow_m3_per_h / 3600.0
    if np.any(np.diff(count) <= 0):
        raise InputError("pulse_times: the indicated volume must grow (forward flow through the meter)")
    levels = np.arange(1.0, math.floor(count[-1]) + 1.0)
    if levels.size == 0:
        return np.empty(0)
    j = np.clip(np.searchsorted(count, levels, side="left") - 1, 0, h.size - 1)
    c0, c1 = count[j], count[j + 1]
    m0, m1 = slope[j] * h[j], slope[j + 1] * h[j]
    u = (levels - c0) / (c1 - c0)
    for _ in range(6):
        u2, u3 = u * u, u * u * u
        value = ((2 * u3 - 3 * u2 + 1) * c0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * c1
                 + (u3 - u2) * m1)
        deriv = (6 * u2 - 6 * u) * c0 + (3 * u2 - 4 * u + 1) * m0 + (-6 * u2 + 6 * u) * c1 + (3 * u2 - 2 * u) * m1
        u = np.clip(u - (value - levels) / deriv, 0.0, 1.0)
    return t[j] + u * h[j]


def quantise_times(times_s, resolution_s: float):
    """Time stamps of a counter with the given resolution (the tick count at the edge)."""
    times = np.asarray(times_s, dtype=float)
    if resolution_s <= 0:
        return times
    return np.floor(times / resolution_s) * resolution_s
