"""The figures printed beside every optimum: nominal and best constant voltage, kinematic bound."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fcopt.design.runs import RigSimulations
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
    """Measuring time at a constant control voltage (``scan``: simulated on the coarse scan's
    output grid, not a candidate for the reported best)."""

    voltage_v: float
    measuring_time_s: float
    scan: bool = False


@dataclass(frozen=True)
class BestConstantVoltage:
    """The best constant voltage found by a 1-D search over the usable voltage range.

    Attributes
    ----------
    voltage_v, measuring_time_s : the best point (on the search's grid; on the problem's after
        :func:`reported_on`).
    evaluations : every (voltage, measuring time) simulated, in order (the coarse scan is
        simulated with a coarser output grid, see :func:`best_constant_voltage`).
    search_range_v : the voltages searched (the usable range unless restricted).
    search_edge : "lower end" or "upper end" when the best value lies at an end of the
        searched range (a longer time may lie beyond it), else "".
    candidates : the best point of each local maximum refined (first the one by the highest
        point of the fine grid; simulated on the problem's grid after :func:`reported_on`).
    """

    voltage_v: float
    measuring_time_s: float
    evaluations: tuple[ConstantVoltageResult, ...]
    search_range_v: tuple[float, float] = (float("nan"), float("nan"))
    search_edge: str = ""
    candidates: tuple[ConstantVoltageResult, ...] = ()


#: A scan run ends once the check valve has switched this often: at such a voltage the motor cannot
#: keep the piston ahead of the gas, the valve chatters for the rest of the stroke (100 switches
#: at 1.4 V for the prototype, each a located event) and no valid window opens while it does.
#: The scan only picks the bracket; the refinement around it runs every simulation in full.
SCAN_MAX_VALVE_SWITCHES = 12

#: Output step of the coarse scan: the window edges move by well under 1 ms against the
#: problem's 2 ms grid, enough to choose the bracket, at a third of the cost of a run.
SCAN_OUTPUT_STEP_S = 0.01


#: A best voltage this close to an end of the searched range is flagged as lying at that end.
EDGE_V = 0.02

#: The fine grid's local maxima refined by a golden section each (T(U) has two near the best in
#: every case measured, ``tools/best_constant_scan.py``; a third costs ~10 runs if one appears).
MAX_REFINED_MAXIMA = 3
#: Where the fine grid is halved and its maxima refined: within this share of its highest
#: measuring time (a fine point 10 mV from a maximum lies up to ~7 % below it).
PEAK_SHARE = 0.8


def _recording(runs: RigSimulations, lo: float, hi: float, *records: list):
    """u -> measuring time at the constant voltage u (clipped to [lo, hi]) simulated by ``runs``,
    each result appended to every list of ``records``."""
    def f(u: float) -> float:
        u = float(min(max(u, lo), hi))
        result = ConstantVoltageResult(u, runs.measuring_time(ConstantVoltage(u)))
        for record in records:
            record.append(result)
        return result.measuring_time_s
    return f


def _golden_max(f, a: float, b: float, tol: float) -> None:
    """Golden-section search for a maximum of ``f`` on ``[a, b]`` to width ``tol`` (``f``
    records the points it simulates)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)


def best_constant_voltage(runs: RigSimulations, *, lower_v: float | None = None, upper_v: float | None = None,
                          coarse_step_v: float = 0.1, fine_step_v: float = 0.02,
                          refine_tol_v: float = 2e-3) -> BestConstantVoltage:
    """Maximise the measuring time over constant voltages in ``[lower_v, upper_v]``.

    The default range is the usable one (:func:`usable_voltage_range`: the inverter's within
    the motor law's). The measuring
    time is non-zero only on a narrow band of voltages (a few tenths of a volt), piecewise
    smooth, and jumps where the condition that ends the window changes. So: a coarse grid
    over the whole range (step <= ``coarse_step_v``, simulated with a 10 ms output grid)
    finds the band, a grid of step ``fine_step_v`` over the best coarse bracket (halved
    where T is near its highest) and a golden-section search around each local maximum of
    that grid (up to :data:`MAX_REFINED_MAXIMA`) refine to ``refine_tol_v``. Only the
    refinement's runs, on the problem's output grid, can be the reported best.
    """
    from fcopt.errors import SolverError
    from fcopt.simulate import Simulator, simulate_problem

    prob = runs.problem
    usable = usable_voltage_range(prob)
    lo_lim = usable[0] if lower_v is None else max(lower_v, usable[0])
    hi_lim = usable[1] if upper_v is None else min(upper_v, usable[1])
    evals: list[ConstantVoltageResult] = []
    scan_options = replace(runs.options, output_step_s=max(runs.options.output_step_s, SCAN_OUTPUT_STEP_S),
                           max_valve_switches=SCAN_MAX_VALVE_SWITCHES)
    scan_sim = Simulator(runs.plant, ConstantVoltage(lo_lim), scan_options)

    def scan(u: float) -> float:
        try:
            t = simulate_problem(prob, ConstantVoltage(float(u)), simulator=scan_sim, initial=runs.initial,
                                 p=runs.p).measuring_time_s
        except SolverError:
            t = 0.0
        evals.append(ConstantVoltageResult(float(u), t, scan=True))
        return t

    refined: list[ConstantVoltageResult] = []
    f = _recording(runs, lo_lim, hi_lim, evals, refined)

    n = max(2, int(math.ceil((hi_lim - lo_lim) / coarse_step_v - 1e-9)) + 1)
    grid = np.linspace(lo_lim, hi_lim, n)
    values = np.array([scan(u) for u in grid])
    k = int(np.argmax(values))
    if values[k] <= 0.0:            # no constant voltage holds the band: nothing to refine
        f(grid[k])
        best = refined[0]
        return BestConstantVoltage(best.voltage_v, best.measuring_time_s, tuple(evals),
                                   (float(lo_lim), float(hi_lim)), "")
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n - 1)]
    fine = np.linspace(a, b, max(3, int(math.ceil((b - a) / fine_step_v - 1e-9)) + 1))
    fine_values = [f(u) for u in fine]

    def refine(a: float, b: float, centre: ConstantVoltageResult) -> ConstantVoltageResult:
        """The best point of the maximum bracketed by [a, b] around ``centre``."""
        n0 = len(refined)
        _golden_max(f, a, b, refine_tol_v)
        return max([centre, *refined[n0:]], key=lambda e: e.measuring_time_s)

    j = int(np.argmax(fine_values))
    candidates = [refine(fine[max(j - 1, 0)], fine[min(j + 1, fine.size - 1)], refined[j])]
    # T(U) has maxima a few hundredths of a volt apart, some narrower than the fine step (the
    # window's end switches from the band to the stroke or the leak budget within ~10 mV, the
    # flanks fall by up to ~20 s/V): the fine points around such a peak can lie below another
    # maximum or rise monotonically past it. So the step is halved where T is within PEAK_SHARE
    # of the highest fine point, and every other local maximum there is refined too.
    top = fine_values[j]
    mids = [0.5 * (fine[i] + fine[i + 1]) for i in range(fine.size - 1)
            if max(fine_values[i], fine_values[i + 1]) >= PEAK_SHARE * top]
    n_mid = len(refined)
    for u in mids:
        f(u)
    pts = sorted(refined[:fine.size] + refined[n_mid:], key=lambda e: e.voltage_v)
    us, ts = np.array([q.voltage_v for q in pts]), [q.measuring_time_s for q in pts]
    peaks = [i for i in range(us.size) if ts[i] > 0.0 and ts[i] >= PEAK_SHARE * top
             and (i == 0 or ts[i] >= ts[i - 1]) and (i == us.size - 1 or ts[i] >= ts[i + 1])]
    for i in sorted(peaks, key=lambda i: -ts[i]):
        lo_i, hi_i = us[max(i - 1, 0)], us[min(i + 1, us.size - 1)]
        if len(candidates) == MAX_REFINED_MAXIMA:
            break
        if not any(lo_i <= c.voltage_v <= hi_i for c in candidates):    # a maximum not refined yet
            candidates.append(refine(lo_i, hi_i, pts[i]))
    best = max(refined, key=lambda e: e.measuring_time_s)
    edge = ""
    if best.measuring_time_s > 0:
        if k == 0 and best.voltage_v - lo_lim <= EDGE_V:
            edge = "lower end"
        elif k == n - 1 and hi_lim - best.voltage_v <= EDGE_V:
            edge = "upper end"
    return BestConstantVoltage(best.voltage_v, best.measuring_time_s, tuple(evals), (float(lo_lim), float(hi_lim)),
                               edge, tuple(candidates))


#: Away from its jumps T(U) agrees between the search's grid and the problem's to ~1e-3 s (at
#: most 9e-4 s at the maxima of the prototype's 8 flows, 90-150 m3/h);
#: a maximum that loses more on the problem's grid sits by a jump that moved between them.
GRID_AGREEMENT_S = 2e-3
#: ... and is refined again on the problem's grid within this half width, to this tolerance.
JUMP_SHIFT_V, JUMP_TOL_V = 5e-3, 5e-4


def _refine_by_jump(runs: RigSimulations, start: ConstantVoltageResult, lo: float, hi: float) -> ConstantVoltageResult:
    """The maximum near ``start`` on ``runs``' grid (golden section within +-JUMP_SHIFT_V, kept
    inside [lo, hi] unless they are nan)."""
    if math.isnan(lo):
        lo, hi = -math.inf, math.inf
    seen = [start]
    f = _recording(runs, lo, hi, seen)
    _golden_max(f, start.voltage_v - JUMP_SHIFT_V, start.voltage_v + JUMP_SHIFT_V, JUMP_TOL_V)
    return max(seen, key=lambda e: e.measuring_time_s)


def reported_on(best: BestConstantVoltage, runs: RigSimulations) -> BestConstantVoltage:
    """The best of ``best``'s maxima (searched on another grid) simulated by ``runs``, the
    problem's grid: the figure `fcopt optimize` and the envelope report.

    The maxima of T(U) can be within a few 1e-4 s of each other, as close as the search's grid
    and the problem's differ, so they are ranked on the problem's grid. Where T(U) jumps next to
    a maximum (the condition that ends the window changes), the jump lies a few mV apart on the
    two grids; such a maximum (one that loses more than :data:`GRID_AGREEMENT_S` on the
    problem's grid) is refined again there, within +-:data:`JUMP_SHIFT_V`.
    """
    lo, hi = best.search_range_v
    tried = []
    for c in best.candidates or (best,):
        here = ConstantVoltageResult(c.voltage_v, runs.measuring_time(ConstantVoltage(c.voltage_v)))
        if here.measuring_time_s < c.measuring_time_s - GRID_AGREEMENT_S:
            here = _refine_by_jump(runs, here, lo, hi)
        tried.append(here)
    top = max(tried, key=lambda e: e.measuring_time_s)
    edge = best.search_edge if abs(top.voltage_v - (lo if best.search_edge == "lower end" else hi)) <= EDGE_V else ""
    return replace(best, voltage_v=top.voltage_v, measuring_time_s=top.measuring_time_s, search_edge=edge,
                   candidates=tuple(tried))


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


def kinematic_bound(runs: RigSimulations) -> KinematicBound:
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
