"""The figures printed beside every optimum: nominal and best constant voltage, kinematic bound."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcopt.design.runs import RigRuns
from fcopt.errors import InfeasibleError
from fcopt.simulate import ConstantVoltage


def usable_voltage_range(problem) -> tuple[float, float]:
    """Voltages a profile may use: the inverter's range within the range the motor law was fitted over."""
    inv, motor = problem.inverter, problem.motor
    lo, hi = max(inv.min_voltage_v, motor.law_min_voltage_v), min(inv.max_voltage_v, motor.law_max_voltage_v)
    if lo >= hi:
        raise InfeasibleError(f"{problem.name}: the inverter's range [{inv.min_voltage_v:g}, {inv.max_voltage_v:g}] V "
                              f"and the motor law's [{motor.law_min_voltage_v:g}, {motor.law_max_voltage_v:g}] V "
                              "do not overlap")
    return lo, hi


@dataclass(frozen=True)
class ConstantVoltageResult:
    """Measuring time at a constant control voltage."""

    voltage_v: float
    measuring_time_s: float


@dataclass(frozen=True)
class BestConstantVoltage:
    """The best constant voltage found by a 1-D search.

    Attributes
    ----------
    voltage_v, measuring_time_s : the best point.
    evaluations : every (voltage, measuring time) simulated, in order.
    """

    voltage_v: float
    measuring_time_s: float
    evaluations: tuple[ConstantVoltageResult, ...]


def best_constant_voltage(runs: RigRuns, *, centre_v: float | None = None, half_width_v: float = 0.3,
                          coarse_points: int = 13, refine_tol_v: float = 2e-3) -> BestConstantVoltage:
    """Maximise the measuring time over constant voltages.

    The measuring time is piecewise smooth in U and jumps where the longest window changes, so
    a coarse grid over ``centre +- half_width`` (clipped to the inverter range) picks the best
    bracket and a golden-section search refines inside it to ``refine_tol_v``.
    """
    prob = runs.problem
    lo_lim, hi_lim = usable_voltage_range(prob)
    centre = prob.baseline.voltage_v if centre_v is None else centre_v
    grid = np.linspace(max(lo_lim, centre - half_width_v), min(hi_lim, centre + half_width_v), coarse_points)
    evals: list[ConstantVoltageResult] = []

    def f(u: float) -> float:
        t = runs.measuring_time(ConstantVoltage(float(u)))
        evals.append(ConstantVoltageResult(float(u), t))
        return t

    values = [f(u) for u in grid]
    k = int(np.argmax(values))
    a = grid[max(k - 1, 0)]
    b = grid[min(k + 1, grid.size - 1)]
    # golden section on [a, b] (maximisation), keeping the coarse best as a fallback
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > refine_tol_v:
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    best = max(evals, key=lambda e: e.measuring_time_s)
    return BestConstantVoltage(best.voltage_v, best.measuring_time_s, tuple(evals))


@dataclass(frozen=True)
class KinematicBound:
    """Upper bound on the measuring time from kinematics alone.

    No profile can measure before the piston has reached the gas velocity; the fastest way
    there is full thrust (the highest voltage of the motor law's range from release, through
    the inverter ramp). From
    that position ``accel_position_m`` on, the piston sweeps the rest of the usable stroke at
    the gas velocity: ``bound_s = (end_of_measurement - accel_position) / gas_velocity``.

    The piston may run slightly slower than the gas while |dp| <= dp_max is held by leakage;
    ``leak_fraction`` is that margin (leakage at dp_max over the flow) and
    ``bound_with_leak_s`` the bound with it, which a profile riding the band edge could in
    principle approach.
    """

    bound_s: float
    bound_with_leak_s: float
    accel_position_m: float
    accel_time_s: float
    gas_velocity_m_per_s: float
    leak_fraction: float


def kinematic_bound(runs: RigRuns) -> KinematicBound:
    """Kinematic upper bound on the measuring time (see :class:`KinematicBound`)."""
    prob = runs.problem
    res = runs.run(ConstantVoltage(usable_voltage_range(prob)[1]))
    tr = res.trajectory
    v_gas = float(tr["gas_velocity_m_per_s"][0])
    v = tr["v_m_per_s"]
    reached = np.nonzero(v >= v_gas)[0]
    if reached.size == 0:
        return KinematicBound(0.0, 0.0, float("nan"), float("nan"), v_gas, float("nan"))
    k = int(reached[0])
    # interpolate the crossing of v = v_gas between samples k-1 and k
    t0, t1, v0, v1 = tr.t_s[k - 1], tr.t_s[k], v[k - 1], v[k]
    frac = (v_gas - v0) / (v1 - v0) if v1 != v0 else 1.0
    t_acc = float(t0 + frac * (t1 - t0))
    s_acc = float(np.interp(t_acc, tr.t_s, tr["s_m"]))
    usable = prob.cylinder.end_of_measurement_m - s_acc
    # leakage at the band edge, by the plant's own law
    leak = float(runs.plant.leak_volume_flow(prob.limits.dp_max_pa, v_gas, runs.p))
    leak_frac = leak / (prob.flow.flow_m3_per_h / 3600.0)
    bound = usable / v_gas
    return KinematicBound(bound_s=float(bound), bound_with_leak_s=float(bound / (1.0 - leak_frac)),
                          accel_position_m=s_acc, accel_time_s=t_acc, gas_velocity_m_per_s=v_gas,
                          leak_fraction=float(leak_frac))
