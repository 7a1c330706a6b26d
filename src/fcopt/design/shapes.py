"""The paper's hand-shaped profile: an overshoot peak, a return, a constant-slope ramp.

A schedule for :class:`fcopt.simulate.Simulator` with five parameters, slew-limited like the
inverter. It is what a careful user tunes by hand (paper §6), the search space of
``--method shooting`` and a starting guess for collocation.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

PARAMETERS = ("u_peak_v", "peak_start_s", "peak_end_s", "u_return_v", "ramp_v_per_s")


@dataclass(frozen=True)
class PeakReturnRamp:
    """U(t): ``u_return`` until ``peak_start``, up to ``u_peak`` at the slew rate, held until
    ``peak_end``, back down to ``u_return`` at the slew rate, then rising at ``ramp_v_per_s``.

    Attributes
    ----------
    u_peak_v, peak_start_s, peak_end_s, u_return_v, ramp_v_per_s : the shape.
    slew_rate_v_per_s : the inverter's limit on |dU/dt| (rise and fall follow it).
    """

    u_peak_v: float
    peak_start_s: float
    peak_end_s: float
    u_return_v: float
    ramp_v_per_s: float
    slew_rate_v_per_s: float

    @property
    def kind(self) -> str:
        """Schedule kind, for summaries."""
        return "peak-return-ramp"

    def values(self) -> np.ndarray:
        """The parameter vector q (order of :data:`PARAMETERS`)."""
        return np.array([self.u_peak_v, self.peak_start_s, self.peak_end_s, self.u_return_v, self.ramp_v_per_s])

    def with_values(self, q) -> "PeakReturnRamp":
        """Same slew limit, new shape parameters."""
        return PeakReturnRamp(*(float(v) for v in q), slew_rate_v_per_s=self.slew_rate_v_per_s)

    def expression(self, t, s):
        """(u_expr, q_symbol) for the simulator."""
        q = ca.SX.sym("q_shape", len(PARAMETERS))
        return self._formula(t, q, ca.fmin, ca.fmax), q

    def voltage_at(self, t_s, s_m=None) -> np.ndarray:
        """Numeric U(t), same formula."""
        return np.asarray(self._formula(np.asarray(t_s, dtype=float), self.values(), np.minimum, np.maximum))

    def _formula(self, t, q, fmin, fmax):
        u_peak, t_a, t_b, u_ret, ramp = (q[i] for i in range(5))
        step = u_peak - u_ret
        slew = self.slew_rate_v_per_s
        rise = fmin(fmax((t - t_a) * slew, 0.0), fmax(step, 0.0))
        fall = fmin(fmax((t - t_b) * slew, 0.0), fmax(step, 0.0))
        t_c = t_b + fmax(step, 0.0) / slew
        return u_ret + rise - fall + ramp * fmax(t - t_c, 0.0)

    def describe(self) -> str:
        """One line for reports."""
        return (f"peak-return-ramp: {self.u_peak_v:.3f} V from {self.peak_start_s:.3f} to {self.peak_end_s:.3f} s, "
                f"back to {self.u_return_v:.3f} V, ramp {self.ramp_v_per_s:.4f} V/s")

    def to_profile(self, t_end_s: float):
        """The same U(t) as a :class:`~fcopt.simulate.VoltageProfile` by time (exact knots)."""
        from fcopt.simulate import VoltageProfile

        step = max(self.u_peak_v - self.u_return_v, 0.0)
        rise = step / self.slew_rate_v_per_s
        t_a = max(self.peak_start_s, 0.0)
        t_b = max(self.peak_end_s, 0.0)
        knots = sorted({0.0, t_a, t_a + rise, t_b, t_b + rise, max(t_end_s, t_b + rise + 1e-3)})
        # the formula is piecewise linear between these times, so sampling it there is exact
        t = np.array(knots)
        return VoltageProfile(by="time", knots=tuple(float(v) for v in t),
                              voltages_v=tuple(float(v) for v in self.voltage_at(t)))
