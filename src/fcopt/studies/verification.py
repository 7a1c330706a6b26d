"""Verification of the plant model: the paper's §4 and the time-step study of seed 000.

Each study simulates the rig several times, condenses every run into :class:`RunFigures`
and states its verdicts as :class:`Check` objects (an inequality with a stated limit):

* ``tolerance``: rtol 1e-5 .. 1e-10 with atol scaled alike (atol = rtol x the problem's
  atol/rtol, i.e. 100 rtol for the prototype); the problem's rtol must give the measuring
  time of rtol 1e-9 within 0.5 %.
* ``grid`` / ``pipe_grid``: cells per cylinder volume 4 .. 32 and pipe cells 2 .. 16, run at a
  tight tolerance (rtol 1e-8) so that the integration error does not hide the discretisation
  error; the problem's grid within 3 % of the finest in measuring time, and the dp and v
  series approach the finest grid's monotonically.
* ``settings``: the problem's tolerance on 8 .. 32 cells with several output steps and a
  higher BDF order (the CVODES default of 5): timings, and the finding that BDF orders above
  2 do not damp the lightly damped acoustic modes (DESIGN.md §7).
* ``voltage``, ``rise_time``, ``flow``: the paper's Figs. 6-8 as inequalities with margins.
* ``initial_state``: perturbed starts converge to the same motion (seed 000 §2.1).
* ``solver``: scipy's Radau IIA on the same right-hand side gives the same run.

:func:`run_verification` runs them all (the ``fcopt verify`` command).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import casadi as ca
import numpy as np

from fcopt.errors import FcoptError, InputError, SolverError
from fcopt.plant import InitialState, Plant, build_plant, steady_initial_state
from fcopt.problem import Problem
from fcopt.results import json_safe, provenance
from fcopt.simulate import ConstantVoltage, SimulationOptions, SimulationResult, Simulator, simulate_problem
from fcopt.simulate.metrics import WindowCriteria, measuring_window
from fcopt.simulate.simulator import output_series

#: progress(done_runs, total_runs, label) after every simulation of a verification
Progress = Callable[[int, int, str], None]


# ---- figures of one run and comparisons -------------------------------------------------------

@dataclass(frozen=True)
class SeriesDifference:
    """Difference of one output between a run and its reference, on the reference's samples.

    Attributes
    ----------
    max_abs : largest absolute difference.
    rms : root mean square difference.
    time_of_max_s : where the largest difference occurs.
    """

    max_abs: float
    rms: float
    time_of_max_s: float


def _unique_samples(t: np.ndarray) -> np.ndarray:
    """Mask keeping the last of repeated times (the state just after an event)."""
    return np.r_[np.diff(t) > 0, True]


def _on_grid(tr, name: str, t_grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``tr[name]`` on ``t_grid``, never across an event.

    A run records an event time twice (before and after the switch); each piece between events
    is interpolated on its own, and at an event time the value after it is taken.
    """
    t = np.asarray(tr.t_s, dtype=float)
    y = np.asarray(tr[name], dtype=float)
    events = np.nonzero(np.diff(t) == 0)[0]
    starts, ends = np.r_[0, events + 1], np.r_[events, t.size - 1]
    out = np.empty(t_grid.size)
    for i, (a, b) in enumerate(zip(starts, ends)):
        mask = np.ones(t_grid.size, dtype=bool)
        if i > 0:
            mask &= t_grid >= t[a]
        if i < starts.size - 1:
            mask &= t_grid < t[b]
        if mask.any():
            out[mask] = np.interp(t_grid[mask], t[a:b + 1], y[a:b + 1])
    return out


def _common_grid(ref, other, t_from_s: float, t_to_s: float = float("inf")) -> np.ndarray:
    t = np.asarray(ref.t_s, dtype=float)
    t = t[_unique_samples(t)]
    t_end = min(float(ref.t_s[-1]), float(other.t_s[-1]), t_to_s)
    return t[(t >= t_from_s) & (t <= t_end)]


def difference_series(ref, other, name: str, *, t_from_s: float = 0.0,
                      t_to_s: float = float("inf")) -> tuple[np.ndarray, np.ndarray]:
    """(t, |other - ref|) of output ``name`` of two trajectory-likes (``t_s`` and ``[name]``).

    Both are interpolated linearly onto the reference's output times from ``t_from_s`` to
    ``t_to_s`` or the end of the shorter run; at repeated event times the state after the event
    is used.
    """
    t = _common_grid(ref, other, t_from_s, t_to_s)
    return t, np.abs(_on_grid(other, name, t) - _on_grid(ref, name, t))


def series_difference(ref, other, name: str, *, t_from_s: float = 0.0,
                      t_to_s: float = float("inf")) -> SeriesDifference:
    """Largest and rms difference of output ``name`` on ``ref``'s samples (see :func:`difference_series`)."""
    t, d = difference_series(ref, other, name, t_from_s=t_from_s, t_to_s=t_to_s)
    if t.size == 0:
        return SeriesDifference(float("nan"), float("nan"), float("nan"))
    k = int(np.argmax(d))
    return SeriesDifference(float(d[k]), float(np.sqrt(np.mean(d ** 2))), float(t[k]))


def _settling_time(ref, other, name: str, bound: float) -> float:
    """Earliest time after which |other - ref| stays below ``bound`` (nan if it never does)."""
    t, d = difference_series(ref, other, name)
    above = np.nonzero(d >= bound)[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] == t.size - 1:
        return float("nan")
    return float(t[above[-1] + 1])


def _max_acceleration(tr) -> float:
    """Largest piston acceleration, by differences of v between output samples (model-free)."""
    t = np.asarray(tr.t_s, dtype=float)
    v = np.asarray(tr["v_m_per_s"], dtype=float)
    dt = np.diff(t)
    ok = dt > 0
    return float(np.max(np.diff(v)[ok] / dt[ok])) if ok.any() else float("nan")


def _mean_over(tr, name: str, window_s: tuple[float, float]) -> float:
    t = np.asarray(tr.t_s, dtype=float)
    keep = _unique_samples(t) & (t >= window_s[0]) & (t <= window_s[1])
    return float(np.mean(np.asarray(tr[name])[keep])) if keep.any() else float("nan")


@dataclass(frozen=True)
class RunFigures:
    """The figures of one simulation in a study (nan where a figure does not apply).

    Attributes
    ----------
    label : what was varied, readable ("rtol 1e-06", "16 cells", "1.95 V").
    value : the varied setting as a number (nan for named cases).
    measuring_time_s, window_start_s, window_end_s : the measuring window (|dp| <= dp_max).
    peak_velocity_m_per_s : largest piston velocity of the run.
    end_velocity_m_per_s : piston velocity at the end of the run (the end of the stroke, where
        every run of a study is at the same position, or the end of the simulated time).
    max_acceleration_m_per_s2 : largest dv/dt between output samples.
    mean_dp_pa : mean dp over the study's dp window (flow study).
    stop_time_s, stop_reason : how the run ended.
    n_steps : integrator steps; wall_time_s : wall time of the simulation.
    measuring_time_change : (T - T_ref) / T_ref against the study's reference run.
    max_dv_m_per_s, rms_dv_m_per_s, max_ddp_pa, rms_ddp_pa : differences of the v and dp
        series to the reference run (over the study's comparison interval).
    settling_time_s : time after which |v - v_ref| stays below the study's bound.
    valve_opened : the check valve opened during the dp window (flow study).
    error : why the run failed ("" if it did not).
    """

    label: str
    value: float
    measuring_time_s: float = float("nan")
    window_start_s: float = float("nan")
    window_end_s: float = float("nan")
    peak_velocity_m_per_s: float = float("nan")
    end_velocity_m_per_s: float = float("nan")
    max_acceleration_m_per_s2: float = float("nan")
    mean_dp_pa: float = float("nan")
    stop_time_s: float = float("nan")
    stop_reason: str = ""
    n_steps: int = 0
    wall_time_s: float = float("nan")
    measuring_time_change: float = float("nan")
    max_dv_m_per_s: float = float("nan")
    rms_dv_m_per_s: float = float("nan")
    max_ddp_pa: float = float("nan")
    rms_ddp_pa: float = float("nan")
    settling_time_s: float = float("nan")
    valve_opened: bool = False
    error: str = ""

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return json_safe(dict(self.__dict__))


def _figures(label: str, value: float, run, *, dp_window_s: tuple[float, float] | None = None) -> RunFigures:
    """Figures of a run (a :class:`SimulationResult` or a :class:`ReplayRun`), or of a failure."""
    if isinstance(run, str):
        return RunFigures(label=label, value=value, error=run)
    tr = run.trajectory
    w = run.window
    mean_dp, opened = float("nan"), False
    if dp_window_s is not None:
        mean_dp = _mean_over(tr, "dp_pa", dp_window_s)
        t = np.asarray(tr.t_s)
        inside = (t >= dp_window_s[0]) & (t <= dp_window_s[1])
        opened = bool(np.any(np.asarray(tr["valve_target"])[inside] > 0.5))
    v = np.asarray(tr["v_m_per_s"])
    return RunFigures(label=label, value=float(value), measuring_time_s=w.duration_s, window_start_s=w.start_s,
                      window_end_s=w.end_s, peak_velocity_m_per_s=float(np.max(v)), end_velocity_m_per_s=float(v[-1]),
                      max_acceleration_m_per_s2=_max_acceleration(tr), mean_dp_pa=mean_dp,
                      stop_time_s=float(tr.stop_time_s), stop_reason=tr.stop_reason,
                      n_steps=int(tr.stats.get("n_steps", 0)), wall_time_s=float(tr.stats.get("wall_time_s", np.nan)),
                      valve_opened=opened)


def _compared(fig: RunFigures, run, ref, *, t_from_s: float = 0.0, settle_bound: float | None = None) -> RunFigures:
    """``fig`` with its differences to the reference run filled in."""
    if isinstance(run, str) or ref is None or isinstance(ref, str):
        return fig
    dv = series_difference(ref.trajectory, run.trajectory, "v_m_per_s", t_from_s=t_from_s)
    ddp = series_difference(ref.trajectory, run.trajectory, "dp_pa", t_from_s=t_from_s)
    t_ref = ref.window.duration_s
    change = (fig.measuring_time_s - t_ref) / t_ref if t_ref > 0 else float("nan")
    settle = (_settling_time(ref.trajectory, run.trajectory, "v_m_per_s", settle_bound)
              if settle_bound is not None else float("nan"))
    return replace(fig, measuring_time_change=change, max_dv_m_per_s=dv.max_abs, rms_dv_m_per_s=dv.rms,
                   max_ddp_pa=ddp.max_abs, rms_ddp_pa=ddp.rms, settling_time_s=settle)


# ---- checks and studies ----------------------------------------------------------------------

@dataclass(frozen=True)
class Check:
    """One verdict: ``value`` compared with ``limit`` as the statement says.

    Attributes
    ----------
    study : key of the study it belongs to.
    name : short name, printed when it fails ("tolerance: rtol 1e-06 vs 1e-09").
    statement : the criterion in words, with its justification.
    value, limit : the measured figure and the bound it is held to.
    passed : whether it holds (a failed run makes every check that needs it fail).
    """

    study: str
    name: str
    statement: str
    value: float
    limit: float
    passed: bool

    def to_dict(self) -> dict:
        """JSON-safe fields."""
        return json_safe(dict(self.__dict__))


def _check(study: str, name: str, statement: str, value: float, limit: float, holds: bool) -> Check:
    return Check(study=study, name=f"{study}: {name}", statement=statement, value=float(value), limit=float(limit),
                 passed=bool(holds) and math.isfinite(value))


@dataclass(frozen=True)
class Study:
    """The runs of one study and its verdicts.

    Attributes
    ----------
    key : identifier ("tolerance", "grid", ...); title : heading for reports.
    parameter : what was varied, with its unit.
    runs : figures of every run, in the order of the varied values.
    reference : label of the run the others are compared with ("" if none).
    checks : the verdicts (empty for a purely informative study).
    notes : definitions and settings, one sentence each.
    results : the runs themselves (trajectories for plots); None for a failed run.
    """

    key: str
    title: str
    parameter: str
    runs: tuple[RunFigures, ...]
    reference: str
    checks: tuple[Check, ...]
    notes: tuple[str, ...] = ()
    results: tuple = field(default=(), repr=False, compare=False)

    @property
    def passed(self) -> bool:
        """True if every check holds."""
        return all(c.passed for c in self.checks)

    def run(self, label: str) -> RunFigures:
        """Figures of the run with this label."""
        for r in self.runs:
            if r.label == label:
                return r
        raise InputError(f"study {self.key}: no run labelled {label!r}; runs: {', '.join(r.label for r in self.runs)}")

    def to_dict(self) -> dict:
        """JSON-safe summary (without the trajectories)."""
        return {"key": self.key, "title": self.title, "parameter": self.parameter, "reference": self.reference,
                "passed": self.passed, "notes": list(self.notes), "runs": [r.to_dict() for r in self.runs],
                "checks": [c.to_dict() for c in self.checks]}


# ---- the plan ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class VerificationPlan:
    """What the studies vary, and the limits of their checks.

    The defaults are the paper's conditions for the prototype rig (§4: 8 + 4 cells, rtol 1e-6,
    Figs. 6-8). Values relative to the problem (voltages around its baseline) are resolved by
    :meth:`for_problem`.

    Attributes
    ----------
    rtols : tolerance sequence; atol = rtol x (problem atol / problem rtol).
    reference_rtol : the problem's rtol is checked against this one.
    tolerance_limit : largest relative change of the measuring time (issue: 0.5 %).
    cells_per_volume, cells_pipe : grid sequences (the finest is the reference).
    grid_rtol : tolerance of the grid studies (tight, so that the discretisation error shows).
    grid_limit : largest relative measuring-time difference of the problem's grid to the finest
        (3 %).
    transient_window_s, transient_dp_limit_pa : the start-up transient (the valve closes and the
        piston settles on its gas springs) and the largest |dp| difference of the problem's grid to
        the finest there (2 Pa: half the optimiser's default margin).
    settings_cells, settings_output_steps_s : grids and output steps of the settings study.
    settings_high_order_cells : grids run with BDF order 5 (CVODES' default) for comparison.
    settings_limit : largest relative spread of measuring times over the output steps (0.5 %,
        as for the tolerance).
    voltages_v : Fig. 6 voltages; velocity_margin_m_per_s : smallest increase of peak and end
        velocity per voltage step (5 mm/s: 15x the largest velocity difference between rtol
        1e-6 and 1e-10 on the prototype, 0.34 mm/s); start_up_tolerance : largest relative
        spread over the voltages of the time the piston needs to reach half the gas velocity
        (2 %: "the acceleration is the same", Fig. 6).
    rise_times_s : Fig. 7 inverter rise times; acceleration_margin : smallest relative increase
        of the max acceleration per shorter rise time (2 %: 7x its spread over rtol 1e-6 / 1e-9
        and output steps 1 / 2 ms, <= 0.3 % on both prototypes); end_velocity_tolerance_m_per_s :
        largest spread of end velocities (1 mm/s, 0.15 % of the gas velocity).
    flows_m3_per_h, flow_voltage_v, dp_window_s : Fig. 8 flows at one voltage and the window
        of the mean dp; dp_margin_pa : |mean dp| up to it counts as "near zero" (half the band).
    settle_after_s, settle_bound_m_per_s : after this time every perturbed start must be within
        this velocity of the reference run (1 s after the motor takes over; 0.3 % of the gas
        velocity); initial_limit : relative measuring-time difference (0.5 %).
    solver_limit : relative measuring-time difference between CVODES and scipy Radau (0.5 %).
    law_changes : the law sensitivities reported by the ``laws`` study: (label, key, factor)
        applied to the problem's value.
    quick : the plan of ``fcopt verify --quick``.
    """

    rtols: tuple[float, ...] = (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
    reference_rtol: float = 1e-9
    tolerance_limit: float = 0.005
    cells_per_volume: tuple[int, ...] = (4, 8, 16, 32)
    cells_pipe: tuple[int, ...] = (2, 4, 8, 16)
    grid_rtol: float = 1e-8
    grid_limit: float = 0.03
    transient_window_s: tuple[float, float] = (0.6, 1.3)
    transient_dp_limit_pa: float = 2.0
    settings_cells: tuple[int, ...] = (8, 16, 32)
    settings_output_steps_s: tuple[float, ...] = (0.0005, 0.002, 0.01)
    settings_high_order_cells: tuple[int, ...] = (8, 16)
    settings_limit: float = 0.005
    voltages_v: tuple[float, ...] = (1.5, 1.75, 1.95, 2.25, 2.5)
    velocity_margin_m_per_s: float = 0.005
    start_up_tolerance: float = 0.02
    rise_times_s: tuple[float, ...] = (0.1, 0.264, 0.5, 1.0)
    acceleration_margin: float = 0.02
    end_velocity_tolerance_m_per_s: float = 1e-3
    flows_m3_per_h: tuple[float, ...] = (55.0, 65.0, 90.0, 116.0, 140.0)
    flow_voltage_v: float = 1.25
    dp_window_s: tuple[float, float] = (2.0, 7.0)
    dp_margin_pa: float = 25.0
    settle_after_s: float = 1.5
    settle_bound_m_per_s: float = 2e-3
    initial_limit: float = 0.005
    solver_limit: float = 0.005
    law_changes: tuple[tuple[str, str, float], ...] = (
        ("leakage a, b x2", "leakage", 2.0), ("leakage a, b x0.5", "leakage", 0.5),
        ("cable mass +10 %", "cable.mass_kg", 1.1), ("cable mass -10 %", "cable.mass_kg", 0.9),
        ("v_S +1 %", "motor.sync_velocity_m_per_s_v", 1.01), ("v_S -1 %", "motor.sync_velocity_m_per_s_v", 0.99),
        ("c +2 %", "motor.current_per_volt_a_per_v", 1.02), ("c -2 %", "motor.current_per_volt_a_per_v", 0.98),
        ("c_R +10 %", "piston.rolling_coefficient", 1.1), ("c_R -10 %", "piston.rolling_coefficient", 0.9),
        ("thrust limit +10 %", "motor.max_force_n", 1.1), ("thrust limit -10 %", "motor.max_force_n", 0.9),
        ("meter zeta x2", "upstream.meter_zeta", 2.0))
    quick: bool = False

    @classmethod
    def for_problem(cls, problem: Problem, *, quick: bool = False) -> "VerificationPlan":
        """The default plan for a problem.

        Voltages are the baseline + (-0.45, -0.2, 0, +0.3, +0.55) V inside the inverter range
        (1.5 .. 2.5 V for the prototype); rise times 0.1, 0.5, 1.0 s and the problem's.
        ``quick`` drops the 32-cell grid, rtol 1e-10 and the BDF-order-5 runs.
        """
        inv = problem.inverter
        u0 = problem.baseline.voltage_v
        volts = sorted({round(min(max(u0 + d, inv.min_voltage_v), inv.max_voltage_v), 6)
                        for d in (-0.45, -0.2, 0.0, 0.3, 0.55)})
        rises = tuple(sorted({0.1, 0.5, 1.0, problem.motor.ramp_rise_time_s}))
        flow_u = min(max(cls.flow_voltage_v, inv.min_voltage_v), inv.max_voltage_v)
        plan = cls(voltages_v=tuple(volts), rise_times_s=rises, flow_voltage_v=flow_u, quick=quick)
        if quick:
            plan = replace(plan, rtols=tuple(r for r in plan.rtols if r >= plan.reference_rtol),
                           cells_per_volume=tuple(n for n in plan.cells_per_volume if n < 32),
                           settings_cells=tuple(n for n in plan.settings_cells if n < 32),
                           settings_high_order_cells=())
        return plan


# ---- running simulations -----------------------------------------------------------------------

class _Runs:
    """Simulations on built plants with reused simulators, counted for progress reports."""

    def __init__(self, progress: Progress | None = None, total: int = 0):
        self.progress = progress
        self.total = total
        self.done = 0

    def tick(self, label: str) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, max(self.total, self.done), label)

    def simulate(self, label: str, problem: Problem, plant: Plant, *, voltage_v: float | None = None,
                 options: SimulationOptions | None = None, initial: InitialState | None = None,
                 simulators: dict | None = None):
        """A :class:`SimulationResult`, or the error message of a failed run."""
        try:
            options = options or SimulationOptions.from_problem(problem)
            schedule = ConstantVoltage(problem.baseline.voltage_v if voltage_v is None else voltage_v)
            sims = {} if simulators is None else simulators
            key = (id(plant), options)
            if key not in sims:
                sims[key] = Simulator(plant, schedule, options)
            p = plant.parameters(problem)
            return simulate_problem(problem, schedule, plant=plant, simulator=sims[key], p=p, initial=initial)
        except FcoptError as exc:
            return f"{type(exc).__name__}: {exc}"
        finally:
            self.tick(label)


def _default(runs: _Runs | None) -> _Runs:
    return runs if runs is not None else _Runs()


def _fmt_rtol(r: float) -> str:
    return f"rtol {r:.0e}"


def _atol_per_rtol(problem: Problem) -> float:
    return problem.simulation.atol / problem.simulation.rtol


# ---- 1. tolerance --------------------------------------------------------------------------------

def tolerance_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
                    _runs: _Runs | None = None) -> Study:
    """Measuring time and dp/v series over the tolerance sequence (atol scaled with rtol)."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    ratio = _atol_per_rtol(problem)
    rtols = sorted(set(plan.rtols) | {problem.simulation.rtol, plan.reference_rtol}, reverse=True)
    results = []
    for rtol in rtols:
        opts = SimulationOptions.from_problem(problem, rtol=rtol, atol=ratio * rtol)
        results.append(runs.simulate(_fmt_rtol(rtol), problem, plant, options=opts))
    ref = results[-1]
    figs = [_compared(_figures(_fmt_rtol(r), r, res), res, ref) for r, res in zip(rtols, results)]
    by_rtol = dict(zip(rtols, results))
    own, reference = by_rtol[problem.simulation.rtol], by_rtol[plan.reference_rtol]
    change = (abs(own.window.duration_s - reference.window.duration_s) / reference.window.duration_s
              if not isinstance(own, str) and not isinstance(reference, str) and reference.window.duration_s > 0
              else float("nan"))
    checks = (_check("tolerance", f"{_fmt_rtol(problem.simulation.rtol)} vs {_fmt_rtol(plan.reference_rtol)}",
                     f"|T({problem.simulation.rtol:.0e}) - T({plan.reference_rtol:.0e})| / T({plan.reference_rtol:.0e})"
                     f" < {plan.tolerance_limit:.1%}: the problem's tolerance fixes the measuring time",
                     change, plan.tolerance_limit, change < plan.tolerance_limit),)
    notes = (f"atol = {ratio:g} x rtol on the scaled states (1 scaled unit ~ 100 Pa, 1 K, the nominal mass flow),"
             f" so the problem's pair rtol {problem.simulation.rtol:g} / atol {problem.simulation.atol:g} is one"
             " point of the sequence",
             f"reference: the tightest run ({_fmt_rtol(rtols[-1])}); BDF order {problem.simulation.max_order}, "
             f"output step {problem.simulation.output_step_s:g} s, {plant.config.cells_per_volume} + "
             f"{plant.config.cells_pipe} cells")
    return Study(key="tolerance", title="Integrator tolerance", parameter="rtol (atol scaled alike)",
                 runs=tuple(figs), reference=_fmt_rtol(rtols[-1]), checks=checks, notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


# ---- 2. grids ------------------------------------------------------------------------------------

def _grid(problem: Problem, key: str, cells: Sequence[int], own: int, plan: VerificationPlan, runs: _Runs,
          what: str) -> Study:
    grid_key = "grid.cells_per_volume" if key == "grid" else "grid.cells_pipe"
    rtol = min(plan.grid_rtol, problem.simulation.rtol)
    base = problem.replace(**{"simulation.rtol": rtol, "simulation.atol": _atol_per_rtol(problem) * rtol})
    cells = sorted(set(cells) | {own})
    results = []
    for n in cells:
        prob_n = base.replace(**{grid_key: n})
        label = f"{n} cells"
        try:
            plant = build_plant(prob_n)
        except FcoptError as exc:
            results.append(f"{type(exc).__name__}: {exc}")
            runs.tick(label)
            continue
        results.append(runs.simulate(label, prob_n, plant))
    ref = results[-1]
    figs = [_compared(_figures(f"{n} cells", n, r), r, ref) for n, r in zip(cells, results)]
    finest = cells[-1]
    own_fig = figs[cells.index(own)]
    change = 0.0 if own == finest and not own_fig.error else abs(own_fig.measuring_time_change)
    checks = [_check(key, f"{own} vs {finest} cells", f"|T({own}) - T({finest})| / T({finest}) < "
                     f"{plan.grid_limit:.0%}: the problem's grid fixes the measuring time", change, plan.grid_limit,
                     change < plan.grid_limit)]
    if key == "grid" and not isinstance(ref, str):
        # the measuring time of a constant voltage is set by a quasi-static balance, the same on
        # every grid: the transient after the valve closes is what tests the gas columns
        a, b = plan.transient_window_s
        own_run = results[cells.index(own)]
        errs = [series_difference(ref.trajectory, r.trajectory, "dp_pa", t_from_s=a, t_to_s=b).max_abs
                if not isinstance(r, str) else float("nan") for r in results]
        own_err = errs[cells.index(own)] if not isinstance(own_run, str) else float("nan")
        checks.append(_check(key, f"dp transient on {own} cells",
                             f"max |dp - dp({finest} cells)| over {a:g}-{b:g} s (the start-up transient, where the "
                             f"gas columns matter) < {plan.transient_dp_limit_pa:g} Pa on the problem's grid; by grid: "
                             + ", ".join(f"{n} cells {e:.3g} Pa" for n, e in zip(cells, errs)),
                             0.0 if own == finest else own_err, plan.transient_dp_limit_pa,
                             own == finest or own_err < plan.transient_dp_limit_pa))
    coarse = figs[:-1]
    # convergence: each refinement brings the series closer to the finest grid's (needs at
    # least two coarser grids to say anything)
    for name, attr, unit in (("dp", "rms_ddp_pa", "Pa"), ("v", "rms_dv_m_per_s", "m/s")):
        if len(coarse) < 2:
            break
        errs = [getattr(f, attr) for f in coarse]
        worst = max(errs[i + 1] / errs[i] if errs[i] > 0 else float("inf") for i in range(len(errs) - 1))
        checks.append(_check(key, f"{name} series converge",
                             f"rms difference of the {name} series to {finest} cells falls with every refinement "
                             f"({', '.join(f'{e:.3g}' for e in errs)} {unit}): largest ratio of successive "
                             "differences < 1", worst, 1.0, worst < 1.0))
    notes = (f"{what}; every run at rtol {rtol:g}, atol {_atol_per_rtol(problem) * rtol:g}: at the problem's "
             "rtol the integration error of v is as large as the discretisation error, and would hide it",
             f"reference: the finest grid ({finest} cells); series compared on its output samples over the "
             "whole run")
    return Study(key=key, title=f"Grid: {what}", parameter="cells", runs=tuple(figs), reference=f"{finest} cells",
                 checks=tuple(checks), notes=notes, results=tuple(None if isinstance(r, str) else r for r in results))


def grid_study(problem: Problem, plan: VerificationPlan | None = None, *, _runs: _Runs | None = None) -> Study:
    """Cells per cylinder volume (4 .. 32): measuring time and series against the finest grid."""
    plan = plan or VerificationPlan.for_problem(problem)
    return _grid(problem, "grid", plan.cells_per_volume, problem.grid.cells_per_volume, plan, _default(_runs),
                 f"cells per cylinder volume ({problem.grid.cells_pipe} pipe cells)")


def pipe_grid_study(problem: Problem, plan: VerificationPlan | None = None, *, _runs: _Runs | None = None) -> Study:
    """Cells of the feed pipe (2 .. 16): measuring time and series against the finest grid."""
    plan = plan or VerificationPlan.for_problem(problem)
    return _grid(problem, "pipe_grid", plan.cells_pipe, problem.grid.cells_pipe, plan, _default(_runs),
                 f"feed-pipe cells ({problem.grid.cells_per_volume} cells per cylinder volume)")


# ---- 2b. integrator settings on fine grids -----------------------------------------------------

def settings_study(problem: Problem, plan: VerificationPlan | None = None, *, _runs: _Runs | None = None) -> Study:
    """The problem's tolerance on 8 .. 32 cells: output steps, atol and BDF order, with timings.

    Reference of each grid: the problem's settings on that grid. The BDF-order-5 rows are
    information (what CVODES does by default), not checks.
    """
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    sim = problem.simulation
    other_order = 5 if sim.max_order != 5 else 2
    figs, results, checks = [], [], []
    for n in plan.settings_cells:
        prob_n = problem.replace(**{"grid.cells_per_volume": n})
        plant = build_plant(prob_n)
        cases = [(f"{n} cells, problem's settings", {})]
        cases += [(f"{n} cells, output step {h:g} s", {"output_step_s": h})
                  for h in plan.settings_output_steps_s if h != sim.output_step_s]
        cases.append((f"{n} cells, atol {sim.atol / 100:g}", {"atol": sim.atol / 100}))
        if n in plan.settings_high_order_cells:
            cases.append((f"{n} cells, BDF order {other_order}", {"max_order": other_order}))
        grid_res = [runs.simulate(label, prob_n, plant, options=SimulationOptions.from_problem(prob_n, **change))
                    for label, change in cases]
        grid_figs = [_compared(_figures(label, n, r), r, grid_res[0]) for (label, _), r in zip(cases, grid_res)]
        figs += grid_figs
        results += [None if isinstance(r, str) else r for r in grid_res]
        # the spread over the output steps (the problem's settings included); nan if a run failed
        times = np.array([f.measuring_time_s for (_, change), f in zip(cases, grid_figs)
                          if set(change) <= {"output_step_s"}])
        spread = float((times.max() - times.min()) / times.max()) if np.all(times > 0) else float("nan")
        listed = ", ".join(f"{h:g}" for h in sorted({sim.output_step_s, *plan.settings_output_steps_s}))
        checks.append(_check("settings", f"output steps on {n} cells",
                             f"measuring times over output steps {listed} s (BDF order {sim.max_order}) agree: "
                             f"relative spread < {plan.settings_limit:.1%}",
                             spread, plan.settings_limit, spread < plan.settings_limit))
    notes = (f"problem's settings: rtol {sim.rtol:g}, atol {sim.atol:g}, BDF order {sim.max_order}, output step "
             f"{sim.output_step_s:g} s; each row changes one of them",
             "the output step matters through the interpolated window edges, event detection at output samples "
             "and the integrator restarts every 100 outputs",
             f"BDF order {other_order} rows are information: orders 3-5 are not A-stable, and the lightly damped "
             "acoustic modes of the gas columns then ring by 100-200 Pa")
    return Study(key="settings", title="Integrator settings on finer grids", parameter="settings",
                 runs=tuple(figs), reference="problem's settings on each grid", checks=tuple(checks), notes=notes,
                 results=tuple(results))


# ---- 3. the paper's parameter studies (Figs. 6-8) ------------------------------------------------

def voltage_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
                  _runs: _Runs | None = None) -> Study:
    """Fig. 6: higher control voltage -> higher peak and end velocity."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    sims: dict = {}
    initial = steady_initial_state(plant, plant.parameters(problem), s0_m=problem.cylinder.start_position_m)
    volts = sorted(plan.voltages_v)
    results = [runs.simulate(f"{u:g} V", problem, plant, voltage_v=u, initial=initial, simulators=sims)
               for u in volts]
    figs = [_figures(f"{u:g} V", u, r) for u, r in zip(volts, results)]
    m = plan.velocity_margin_m_per_s
    checks = []
    starts = [_time_to_reach(r, 0.5) for r in results]
    finite = [t for t in starts if math.isfinite(t)]
    spread = (max(finite) - min(finite)) / min(finite) if len(finite) == len(starts) and finite else float("nan")
    checks.append(_check("voltage", "the same start-up",
                         f"the time to reach half the gas velocity agrees within {plan.start_up_tolerance:.0%} over "
                         f"the voltages ({', '.join(f'{t:.3f}' for t in starts)} s; paper Fig. 6: 'the acceleration "
                         "is the same'); relative spread", spread, plan.start_up_tolerance,
                         spread < plan.start_up_tolerance))
    for name, attr in (("peak velocity", "peak_velocity_m_per_s"), ("end velocity", "end_velocity_m_per_s")):
        steps = [getattr(b, attr) - getattr(a, attr) for a, b in zip(figs[:-1], figs[1:])]
        smallest = min(steps) if steps else float("nan")
        checks.append(_check("voltage", f"{name} rises with voltage",
                             f"each higher voltage raises the {name} by more than {m:g} m/s (paper Fig. 6); "
                             "smallest step", smallest, m, smallest > m))
    notes = (f"constant control voltage from release, {problem.flow.flow_m3_per_h:g} m3/h",
             "peak velocity: largest v of the run; end velocity: v at the end of the run (the end of the stroke, "
             "the same position for every run)",
             "start-up: the time from release to half the gas velocity; while the inverter's current limit caps "
             "the thrust it is the same at every voltage")
    return Study(key="voltage", title="Control voltage (paper Fig. 6)", parameter="control voltage / V",
                 runs=tuple(figs), reference="", checks=tuple(checks), notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


def _time_to_reach(run, fraction: float) -> float:
    """Time at which the piston first reaches ``fraction`` of the gas velocity (nan if never)."""
    if isinstance(run, str):
        return float("nan")
    tr = run.trajectory
    v = np.asarray(tr["v_m_per_s"])
    target = fraction * float(tr["gas_velocity_m_per_s"][0])
    k = np.nonzero(v >= target)[0]
    if k.size == 0 or k[0] == 0:
        return float("nan")
    i = int(k[0])
    t = np.asarray(tr.t_s)
    return float(t[i - 1] + (t[i] - t[i - 1]) * (target - v[i - 1]) / (v[i] - v[i - 1]))


def rise_time_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
                    _runs: _Runs | None = None) -> Study:
    """Fig. 7: shorter inverter rise time -> higher acceleration, the same end velocity."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    sims: dict = {}
    rises = sorted(plan.rise_times_s)
    results = []
    for rt in rises:
        prob_r = problem.replace(**{"motor.ramp_rise_time_s": rt})
        init = steady_initial_state(plant, plant.parameters(prob_r), s0_m=prob_r.cylinder.start_position_m)
        results.append(runs.simulate(f"{rt:g} s", prob_r, plant, initial=init, simulators=sims))
    own = problem.motor.ramp_rise_time_s
    ref = results[rises.index(own)] if own in rises else results[0]
    figs = [_compared(_figures(f"{rt:g} s", rt, r), r, ref) for rt, r in zip(rises, results)]
    gains = [a.max_acceleration_m_per_s2 / b.max_acceleration_m_per_s2 - 1.0 for a, b in zip(figs[:-1], figs[1:])]
    smallest = min(gains) if gains else float("nan")
    ends = [f.end_velocity_m_per_s for f in figs]
    spread = max(ends) - min(ends)
    tol = plan.end_velocity_tolerance_m_per_s
    checks = (
        _check("rise_time", "shorter rise, higher acceleration",
               f"each shorter rise time raises the max acceleration by more than {plan.acceleration_margin:.0%} "
               "(paper Fig. 7); smallest relative gain", smallest, plan.acceleration_margin,
               smallest > plan.acceleration_margin),
        _check("rise_time", "same end velocity",
               f"end velocities agree within {tol:g} m/s (paper Fig. 7: 'almost the same at the end'); spread",
               spread, tol, spread < tol),
    )
    notes = (f"constant {problem.baseline.voltage_v:g} V; [motor] ramp_rise_time_s varied (10-90 % of the current), "
             f"its 10 % point fixed at ramp_start_s = {problem.motor.ramp_start_s:g} s",
             "max acceleration: largest dv/dt between output samples; end velocity: v at the end of the stroke")
    return Study(key="rise_time", title="Inverter rise time (paper Fig. 7)", parameter="rise time / s",
                 runs=tuple(figs), reference=f"{own:g} s", checks=checks, notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


def _dp_class(mean_dp: float, margin: float) -> int:
    """-1 negative, 0 near zero, +1 positive (nan counts as near zero and fails elsewhere)."""
    if not math.isfinite(mean_dp):
        return 0
    return -1 if mean_dp < -margin else (1 if mean_dp > margin else 0)


def flow_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
               _runs: _Runs | None = None) -> Study:
    """Fig. 8: at one voltage, lower flow -> negative dp, higher flow -> positive dp."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    sims: dict = {}
    flows = sorted(plan.flows_m3_per_h)
    u = plan.flow_voltage_v
    results = []
    for q in flows:
        prob_q = problem.replace(**{"flow.flow_m3_per_h": q})
        label = f"{q:g} m3/h"
        try:
            init = steady_initial_state(plant, plant.parameters(prob_q), s0_m=prob_q.cylinder.start_position_m)
        except FcoptError as exc:
            results.append(f"{type(exc).__name__}: {exc}")
            runs.tick(label)
            continue
        results.append(runs.simulate(label, prob_q, plant, voltage_v=u, initial=init, simulators=sims))
    figs = [_figures(f"{q:g} m3/h", q, r, dp_window_s=plan.dp_window_s) for q, r in zip(flows, results)]
    m = plan.dp_margin_pa
    classes = [_dp_class(f.mean_dp_pa, m) for f in figs]
    # violations: a class that falls back along the flows, a lowest flow that is not negative, a
    # highest flow that is not positive, a failed run
    violations = (sum(1 for x, y in zip(classes[:-1], classes[1:]) if y < x) + (classes[0] != -1)
                  + (classes[-1] != 1) + sum(1 for f in figs if f.error))
    names = {-1: "negative", 0: "near zero", 1: "positive"}
    a, b = plan.dp_window_s
    checks = (
        _check("flow", "dp sign follows the flow",
               f"mean dp over {a:g}-{b:g} s is negative (< -{m:g} Pa) at the lowest flow, positive (> {m:g} Pa) at "
               "the highest, and never falls back to a lower class along the flows (paper Fig. 8); classes: "
               + ", ".join(f"{f.label} {names[c]}" for f, c in zip(figs, classes)) + "; violations",
               float(violations), 0.0, violations == 0),
    )
    notes = (f"constant {u:g} V at every flow; the flow enters as a parameter of one built plant (its scaling "
             f"from {problem.flow.flow_m3_per_h:g} m3/h)",
             f"mean dp: average of dp over {a:g}-{b:g} s (after the acceleration); |mean dp| <= {m:g} Pa (half the "
             "band) counts as near zero",
             "once the check valve opens (at its opening pressure) it caps dp, so mean dp need not grow with the "
             "flow beyond that; the check asks for the sign only")
    return Study(key="flow", title="Air flow rate (paper Fig. 8)", parameter="flow / (m3/h)", runs=tuple(figs),
                 reference="", checks=checks, notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


# ---- 3b. what the figures depend on: the empirical laws' coefficients ----------------------------

def law_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
              _runs: _Runs | None = None) -> Study:
    """The baseline's measuring time and window when one empirical coefficient changes.

    Informative (no checks): the coefficients of the motor, leakage, cable and meter laws are
    empirical, and this shows how much the verified figures rest on each of them.
    """
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    sims: dict = {}
    cases = [("nominal", problem)]
    for label, key, factor in plan.law_changes:
        keys = ("leakage.a_m3_per_s_sqrt_pa", "leakage.b_m3_per_s") if key == "leakage" else (key,)
        cases.append((label, problem.replace(**{k: problem.get(k) * factor for k in keys})))
    results = []
    for label, prob in cases:
        try:
            init = steady_initial_state(plant, plant.parameters(prob), s0_m=prob.cylinder.start_position_m)
        except FcoptError as exc:
            results.append(f"{type(exc).__name__}: {exc}")
            runs.tick(label)
            continue
        results.append(runs.simulate(label, prob, plant, initial=init, simulators=sims))
    ref = results[0]
    figs = [_compared(_figures(label, float(i), r), r, ref) for i, ((label, _), r) in enumerate(zip(cases, results))]
    notes = (f"constant {problem.baseline.voltage_v:g} V (the baseline); each run changes one coefficient by the "
             "stated factor, everything else as in the problem file",
             "ΔT / T against the nominal run; the window's start and end show where the change acts (start-up or "
             "drift)")
    return Study(key="laws", title="Law coefficients (what the figures depend on)", parameter="coefficient change",
                 runs=tuple(figs), reference="nominal", checks=(), notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


# ---- 4. initial-state independence ---------------------------------------------------------------

def _perturbed(plant: Plant, p: np.ndarray, initial: InitialState, kind: str) -> InitialState:
    """A start that differs from the steady one in a stated way (scaled states: 1 ~ 100 Pa, 1 K)."""
    x = initial.x.copy()
    valve = initial.valve_open
    names = plant.state_names
    if kind == "gas +50 Pa in volume 1, +1 K everywhere":
        for i, n in enumerate(names):
            if n.startswith("rho_1"):
                x[i] += 0.5
            if n.startswith("T_"):
                x[i] += 1.0
    elif kind == "gas -50 Pa in volume 2":
        for i, n in enumerate(names):
            if n.startswith("rho_2"):
                x[i] -= 0.5
    elif kind == "check valve closed":
        x[plant.index["valve"]] = 0.0
        valve = 0.0
    elif kind == "initial velocity +0.05 m/s":
        x[plant.index["v"]] += 0.05 / plant.states[plant.index["v"]].scale
    elif kind == "initial velocity -0.02 m/s":
        x[plant.index["v"]] -= 0.02 / plant.states[plant.index["v"]].scale
    else:
        raise InputError(f"initial-state study: unknown perturbation {kind!r}")
    return InitialState(x=x, valve_open=valve, dp_pa=float(plant.dp(x, p)), residual=float("nan"))


#: The perturbed starts of the initial-state study.
PERTURBATIONS: tuple[str, ...] = ("gas +50 Pa in volume 1, +1 K everywhere", "gas -50 Pa in volume 2",
                                  "check valve closed", "initial velocity +0.05 m/s", "initial velocity -0.02 m/s")


def initial_state_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
                        _runs: _Runs | None = None) -> Study:
    """Perturbed starts converge to the motion from the steady start (seed 000 §2.1)."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    sims: dict = {}
    p = plant.parameters(problem)
    steady = steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
    ref = runs.simulate("steady start", problem, plant, initial=steady, simulators=sims)
    results, figs = [ref], [_figures("steady start", float("nan"), ref)]
    for kind in PERTURBATIONS:
        r = runs.simulate(kind, problem, plant, initial=_perturbed(plant, p, steady, kind), simulators=sims)
        results.append(r)
        figs.append(_compared(_figures(kind, float("nan"), r), r, ref, t_from_s=plan.settle_after_s,
                              settle_bound=plan.settle_bound_m_per_s))
    worst_v = max((f.max_dv_m_per_s for f in figs[1:]), default=float("nan"))
    worst_t = max((abs(f.measuring_time_change) for f in figs[1:]), default=float("nan"))
    if any(f.error for f in figs):
        worst_v = worst_t = float("nan")
    ts = plan.settle_after_s
    checks = (
        _check("initial_state", "velocity converges",
               f"after {ts:g} s every perturbed start is within {plan.settle_bound_m_per_s:g} m/s of the steady "
               f"start's velocity (0.3 % of the gas velocity); largest |dv| after {ts:g} s",
               worst_v, plan.settle_bound_m_per_s, worst_v < plan.settle_bound_m_per_s),
        _check("initial_state", "same measuring time",
               f"measuring times within {plan.initial_limit:.1%} of the steady start's; largest relative difference",
               worst_t, plan.initial_limit, worst_t < plan.initial_limit),
    )
    notes = ("reference: the steady held-piston start (root of the plant's right-hand side); the perturbations act "
             "at t = 0 on the scaled states",
             f"max |dv|, |ddp| are taken over t >= {ts:g} s; settling time: from when |dv| stays below "
             f"{plan.settle_bound_m_per_s:g} m/s")
    return Study(key="initial_state", title="Initial-state independence (seed 000 §2.1)", parameter="start",
                 runs=tuple(figs), reference="steady start", checks=checks, notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in results))


# ---- 5. an independent integrator ---------------------------------------------------------------

def event_segments(trajectory) -> tuple[tuple[float, float, float], ...]:
    """(t_start, t_end, valve_target) of the intervals between the valve events of a run."""
    t = np.asarray(trajectory.t_s, dtype=float)
    target = np.asarray(trajectory["valve_target"], dtype=float)
    switches = np.nonzero(np.diff(target) != 0)[0]
    bounds = [t[0]] + [t[k + 1] for k in switches] + [t[-1]]
    targets = [target[0]] + [target[k + 1] for k in switches]
    return tuple((float(a), float(b), float(g)) for a, b, g in zip(bounds[:-1], bounds[1:], targets) if b > a)


@dataclass(frozen=True)
class ReplayRun:
    """A run of scipy's ``solve_ivp`` on the plant's right-hand side, replaying given valve events.

    Attributes
    ----------
    t_s, x : output times and scaled states (one column per time).
    outputs : ``s_m``, ``v_m_per_s``, ``dp_pa``, ``valve_target`` on those times.
    window : its measuring window.
    n_rhs, n_jac, n_lu : right-hand side and Jacobian evaluations, LU decompositions.
    wall_time_s : wall time of the ``solve_ivp`` calls.
    """

    t_s: np.ndarray
    x: np.ndarray
    outputs: dict
    window: object
    n_rhs: int
    n_jac: int
    n_lu: int
    wall_time_s: float
    stop_time_s: float
    stop_reason: str = "replayed"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]

    @property
    def trajectory(self) -> "ReplayRun":
        """Itself (so that a replay compares like a :class:`SimulationResult`)."""
        return self

    @property
    def stats(self) -> dict:
        """Integrator statistics in the simulator's vocabulary."""
        return {"n_steps": 0, "n_rhs": self.n_rhs, "wall_time_s": self.wall_time_s}


def radau_functions(plant: Plant, schedule, p: np.ndarray) -> tuple[ca.Function, ca.Function]:
    """``(x, valve_target) -> xdot`` and its exact dense Jacobian.

    Built from ``plant.f`` with the parameters ``p`` and the schedule's values fixed.
    """
    x = ca.SX.sym("x", plant.nx)
    target = ca.SX.sym("valve_target")
    u_expr, q = schedule.expression(x[0], x[1])
    ode = plant.f(x, u_expr, ca.DM(p), target)
    ode = ca.substitute(ode, q, ca.SX(ca.DM(schedule.values())))
    rhs = ca.Function("radau_rhs", [x, target], [ode])
    jac = ca.Function("radau_jac", [x, target], [ca.densify(ca.jacobian(ode, x))])
    return rhs, jac


def radau_replay(problem: Problem, plant: Plant, schedule, reference: SimulationResult, *,
                 p: np.ndarray | None = None, rtol: float | None = None, atol: float | None = None,
                 functions: tuple[ca.Function, ca.Function] | None = None) -> ReplayRun:
    """Integrate with scipy's Radau IIA (order 5) through the valve events of ``reference``.

    Between events the valve target is fixed to the reference run's; outputs are on the
    reference's sample times, so the two runs compare sample by sample. scipy gets the event
    times for free, which favours it in a timing comparison.
    """
    from scipy.integrate import solve_ivp

    p = plant.parameters(problem) if p is None else p
    opts = reference.options
    rtol = opts.rtol if rtol is None else rtol
    atol = opts.atol if atol is None else atol
    rhs, jac = functions or radau_functions(plant, schedule, p)
    tr = reference.trajectory
    t_ref = np.asarray(tr.t_s)
    x = np.asarray(reference.initial.x, dtype=float).copy()
    ts, xs, targets = [], [], []
    n_rhs = n_jac = n_lu = 0
    wall = 0.0
    for a, b, target in event_segments(tr):
        inside = t_ref[(t_ref > a) & (t_ref < b)]
        t_eval = np.unique(np.r_[a, inside, b])
        t0 = time.perf_counter()
        sol = solve_ivp(lambda _t, y, g=target: np.asarray(rhs(y, g)).ravel(), (a, b), x, method="Radau",
                        t_eval=t_eval, rtol=rtol, atol=atol, jac=lambda _t, y, g=target: np.asarray(jac(y, g)))
        wall += time.perf_counter() - t0
        if sol.status != 0:
            raise SolverError(f"scipy Radau failed between {a:g} and {b:g} s: {sol.message}")
        n_rhs, n_jac, n_lu = n_rhs + sol.nfev, n_jac + sol.njev, n_lu + sol.nlu
        ts.append(sol.t)
        xs.append(sol.y)
        targets.append(np.full(sol.t.size, target))
        x = sol.y[:, -1].copy()
    t = np.concatenate(ts)
    xx = np.hstack(xs)
    valve_targets = np.concatenate(targets)
    outputs = output_series(plant, schedule, xx, p, valve_targets)
    outputs.update(t_s=t, valve_target=valve_targets)
    window = measuring_window(outputs, WindowCriteria.from_problem(problem, plant.nominal_mass_flow_kg_per_s))
    return ReplayRun(t_s=t, x=xx, outputs=outputs, window=window, n_rhs=n_rhs, n_jac=n_jac, n_lu=n_lu,
                     wall_time_s=wall, stop_time_s=float(t[-1]))


def solver_study(problem: Problem, plan: VerificationPlan | None = None, *, plant: Plant | None = None,
                 _runs: _Runs | None = None) -> Study:
    """CVODES (BDF, order 2) against scipy's Radau IIA (order 5) at the same tolerances."""
    plan = plan or VerificationPlan.for_problem(problem)
    runs = _default(_runs)
    plant = plant or build_plant(problem)
    schedule = ConstantVoltage(problem.baseline.voltage_v)
    ref = runs.simulate("CVODES BDF", problem, plant)
    label = "scipy Radau IIA"
    if isinstance(ref, str):
        radau = ref
        runs.tick(label)
    else:
        try:
            radau = radau_replay(problem, plant, schedule, ref)
        except FcoptError as exc:
            radau = f"{type(exc).__name__}: {exc}"
        runs.tick(label)
    figs = (_figures("CVODES BDF", float("nan"), ref),
            _compared(_figures(label, float("nan"), radau), radau, ref))
    change = abs(figs[1].measuring_time_change)
    checks = (_check("solver", "CVODES vs scipy Radau",
                     f"|T(Radau) - T(CVODES)| / T(CVODES) < {plan.solver_limit:.1%} (paper §4: 'other solvers do "
                     "not change the model trajectory')", change, plan.solver_limit, change < plan.solver_limit),)
    sim = problem.simulation
    notes = (f"both at rtol {sim.rtol:g}, atol {sim.atol:g} on the same CasADi right-hand side (plant.f); Radau "
             "gets the exact Jacobian",
             "Radau replays the CVODES run's valve events (the target is fixed between them), so both integrate the "
             "same piecewise-smooth ODE")
    return Study(key="solver", title="Independent integrator", parameter="integrator", runs=figs,
                 reference="CVODES BDF", checks=checks, notes=notes,
                 results=tuple(None if isinstance(r, str) else r for r in (ref, radau)))


# ---- all of it ---------------------------------------------------------------------------------

_STUDIES = (("tolerance", tolerance_study), ("grid", grid_study), ("pipe_grid", pipe_grid_study),
            ("settings", settings_study), ("voltage", voltage_study), ("rise_time", rise_time_study),
            ("flow", flow_study), ("laws", law_study), ("initial_state", initial_state_study),
            ("solver", solver_study))


def planned_runs(problem: Problem, plan: VerificationPlan, key: str) -> int:
    """Number of simulations study ``key`` makes (for progress bars)."""
    sim = problem.simulation
    n_steps = len([h for h in plan.settings_output_steps_s if h != sim.output_step_s])
    counts = {
        "tolerance": len(set(plan.rtols) | {sim.rtol, plan.reference_rtol}),
        "grid": len(set(plan.cells_per_volume) | {problem.grid.cells_per_volume}),
        "pipe_grid": len(set(plan.cells_pipe) | {problem.grid.cells_pipe}),
        "settings": sum(2 + n_steps + (n in plan.settings_high_order_cells) for n in plan.settings_cells),
        "voltage": len(plan.voltages_v),
        "rise_time": len(plan.rise_times_s),
        "flow": len(plan.flows_m3_per_h),
        "laws": 1 + len(plan.law_changes),
        "initial_state": 1 + len(PERTURBATIONS),
        "solver": 2,
    }
    return counts[key]


@dataclass(frozen=True)
class VerificationReport:
    """Every study of a verification, its verdicts and where it came from.

    Attributes
    ----------
    problem : the verified problem; plan : what was varied.
    studies : in the order they ran; wall_time_s : total.
    """

    problem: Problem
    plan: VerificationPlan
    studies: tuple[Study, ...]
    wall_time_s: float

    @property
    def checks(self) -> tuple[Check, ...]:
        """Every check of every study."""
        return tuple(c for s in self.studies for c in s.checks)

    @property
    def failed(self) -> tuple[Check, ...]:
        """The checks that do not hold."""
        return tuple(c for c in self.checks if not c.passed)

    @property
    def passed(self) -> bool:
        """True if every check holds."""
        return not self.failed

    def study(self, key: str) -> Study:
        """The study with this key."""
        for s in self.studies:
            if s.key == key:
                return s
        raise InputError(f"verification: no study {key!r}; studies: {', '.join(s.key for s in self.studies)}")

    def summary(self) -> dict:
        """JSON-safe content of ``verification.json``."""
        sim = self.problem.simulation
        return json_safe({
            "command": "verify",
            "problem": self.problem.name,
            "quick": self.plan.quick,
            "passed": self.passed,
            "failed_checks": [c.name for c in self.failed],
            "checks": [c.to_dict() for c in self.checks],
            "studies": {s.key: s.to_dict() for s in self.studies},
            "plan": dict(self.plan.__dict__),
            "provenance": provenance(
                self.problem,
                solver={"integrator": "cvodes (SUNDIALS, BDF, through CasADi)", "rtol": sim.rtol,
                        "atol_scaled": sim.atol, "max_order": sim.max_order, "output_step_s": sim.output_step_s},
                discretisation={"cells_per_volume": self.problem.grid.cells_per_volume,
                                "cells_pipe": self.problem.grid.cells_pipe},
                wall_time_s=self.wall_time_s),
        })

    def markdown(self) -> str:
        """The readable report (``verification.md``)."""
        return _markdown(self)


def run_verification(problem: Problem, *, quick: bool = False, plan: VerificationPlan | None = None,
                     studies: Sequence[str] | None = None, progress: Progress | None = None) -> VerificationReport:
    """Run the verification studies of a problem.

    Parameters
    ----------
    problem : the problem (its settings are the ones verified).
    quick : skip the 32-cell grid, rtol 1e-10 and the BDF-order-5 runs.
    plan : what to vary (default :meth:`VerificationPlan.for_problem`).
    studies : keys of the studies to run (default: all, in the order of the report).
    progress : called as ``progress(done_runs, total_runs, label)`` after every simulation.
    """
    plan = plan or VerificationPlan.for_problem(problem, quick=quick)
    keys = [k for k, _ in _STUDIES] if studies is None else list(studies)
    known = dict(_STUDIES)
    for k in keys:
        if k not in known:
            raise InputError(f"verification: unknown study {k!r}; known: {', '.join(known)}")
    t0 = time.perf_counter()
    runs = _Runs(progress, sum(planned_runs(problem, plan, k) for k in keys))
    plant = build_plant(problem)
    done = []
    for k in keys:
        fn = known[k]
        if k in ("tolerance", "voltage", "rise_time", "flow", "laws", "initial_state", "solver"):
            done.append(fn(problem, plan, plant=plant, _runs=runs))
        else:
            done.append(fn(problem, plan, _runs=runs))
    return VerificationReport(problem=problem, plan=plan, studies=tuple(done), wall_time_s=time.perf_counter() - t0)


# ---- the Markdown report ----------------------------------------------------------------------

def _f(value, fmt: str) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "–"
    return format(value, fmt)


#: Keys of the studies, in the order of the report.
STUDY_KEYS: tuple[str, ...] = tuple(k for k, _ in _STUDIES)

#: Columns of each study's table: (header, attribute, format).
_T = ("T / s", "measuring_time_s", ".4f")
_DT = ("ΔT / T", "measuring_time_change", ".2e")
_STEPS = ("steps", "n_steps", "d")
_WALL = ("wall / s", "wall_time_s", ".3f")
_COLUMNS = {
    "tolerance": (("run", "label", "s"), _T, _DT, ("rms Δdp / Pa", "rms_ddp_pa", ".3g"),
                  ("max Δv / (m/s)", "max_dv_m_per_s", ".2e"), _STEPS, _WALL),
    "grid": (("run", "label", "s"), _T, _DT, ("rms Δdp / Pa", "rms_ddp_pa", ".3g"),
             ("max Δdp / Pa", "max_ddp_pa", ".3g"),
             ("rms Δv / (m/s)", "rms_dv_m_per_s", ".2e"), _STEPS, _WALL),
    "settings": (("run", "label", "s"), _T, _DT, ("max Δdp / Pa", "max_ddp_pa", ".3g"), _STEPS, _WALL),
    "voltage": (("voltage", "label", "s"), ("peak v / (m/s)", "peak_velocity_m_per_s", ".4f"),
                ("end v / (m/s)", "end_velocity_m_per_s", ".4f"),
                ("max a / (m/s²)", "max_acceleration_m_per_s2", ".3f"), ("T / s", "measuring_time_s", ".3f"),
                ("end of run / s", "stop_time_s", ".3f"), ("ended by", "stop_reason", "s")),
    "rise_time": (("rise time", "label", "s"), ("max a / (m/s²)", "max_acceleration_m_per_s2", ".3f"),
                  ("peak v / (m/s)", "peak_velocity_m_per_s", ".4f"),
                  ("end v / (m/s)", "end_velocity_m_per_s", ".6f"), ("T / s", "measuring_time_s", ".3f"),
                  ("end of run / s", "stop_time_s", ".3f")),
    "flow": (("flow", "label", "s"), ("mean dp / Pa", "mean_dp_pa", ".1f"), ("valve opened", "valve_opened", "s"),
             ("end v / (m/s)", "end_velocity_m_per_s", ".4f"), ("T / s", "measuring_time_s", ".3f")),
    "laws": (("change", "label", "s"), _T, _DT, ("window from / s", "window_start_s", ".3f"),
             ("window to / s", "window_end_s", ".3f"), ("max Δdp / Pa", "max_ddp_pa", ".3g")),
    "initial_state": (("start", "label", "s"), _T, _DT, ("max Δv late / (m/s)", "max_dv_m_per_s", ".2e"),
                      ("max Δdp late / Pa", "max_ddp_pa", ".3g"), ("settled at / s", "settling_time_s", ".3f")),
    "solver": (("integrator", "label", "s"), _T, _DT, ("max Δdp / Pa", "max_ddp_pa", ".3g"),
               ("max Δv / (m/s)", "max_dv_m_per_s", ".2e"), _WALL),
}
_COLUMNS["pipe_grid"] = _COLUMNS["grid"]


def _cell(run: RunFigures, attr: str, fmt: str) -> str:
    value = getattr(run, attr)
    if attr == "label" and run.error:
        return f"{value} (failed: {run.error})"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return _f(value, fmt)


def _markdown(report: VerificationReport) -> str:
    prob = report.problem
    sim = prob.simulation
    lines = [f"# Verification of the plant model: {prob.name}", "",
             f"Problem file `{prob.source}` (sha256 `{prob.sha256[:12]}…`)"
             + (f", overrides: {', '.join(prob.overrides)}" if prob.overrides else "") + ".",
             f"Problem's settings: {prob.grid.cells_per_volume} cells per cylinder volume, {prob.grid.cells_pipe} pipe "
             f"cells, CVODES rtol {sim.rtol:g}, atol {sim.atol:g} (scaled), BDF order ≤ {sim.max_order}, output step "
             f"{sim.output_step_s:g} s." + (" Quick run: no 32-cell grid, no rtol 1e-10, no BDF-order-5 runs."
                                            if report.plan.quick else ""),
             f"Verdict: **{'all checks pass' if report.passed else f'{len(report.failed)} check(s) FAIL'}** "
             f"({len(report.checks)} checks, {report.wall_time_s:.1f} s).", "",
             "T is the measuring time: the valid window of the problem's `[limits]` (|Δp| ≤ "
             f"{prob.limits.dp_max_pa:g} Pa, the check valve shut, the meter flow steady, the leak within its budget, "
             f"the piston moving and before {prob.cylinder.end_of_measurement_m:g} m); Δ are "
             "differences to the study's reference run on its output samples.", "",
             "## Checks", "", "| check | value | limit | result |", "| --- | --- | --- | --- |"]
    for c in report.checks:
        verdict = "pass" if c.passed else "**FAIL**"
        lines.append(f"| {c.name} | {_f(c.value, '.3g')} | {_f(c.limit, '.3g')} | {verdict} |")
    lines.append("")
    for s in report.studies:
        lines += [f"## {s.title}", ""]
        lines += [f"- {n}" for n in s.notes]
        lines.append("")
        cols = _COLUMNS[s.key]
        lines.append("| " + " | ".join(h for h, _, _ in cols) + " |")
        lines.append("| " + " | ".join("---" for _ in cols) + " |")
        for r in s.runs:
            lines.append("| " + " | ".join(_cell(r, a, f) for _, a, f in cols) + " |")
        lines.append("")
        for c in s.checks:
            lines.append(f"- {'pass' if c.passed else '**FAIL**'}: {c.statement}: {_f(c.value, '.3g')} "
                         f"(limit {_f(c.limit, '.3g')})")
        lines.append("")
    return "\n".join(lines)


__all__ = ["Check", "PERTURBATIONS", "Progress", "ReplayRun", "RunFigures", "STUDY_KEYS", "SeriesDifference", "Study",
           "VerificationPlan", "VerificationReport", "difference_series", "event_segments", "flow_study", "grid_study",
           "initial_state_study", "law_study", "pipe_grid_study", "planned_runs", "radau_functions", "radau_replay",
           "rise_time_study", "run_verification", "series_difference", "settings_study", "solver_study",
           "tolerance_study", "voltage_study"]
