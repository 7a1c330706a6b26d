"""Verification of an optimum by forward simulation with the independent integrator.

The optimal control is re-simulated by the plant simulator (CVODES, exact valve hysteresis)
on the problem's grid at its tolerance, and on a finer grid at a tighter tolerance. The
reported measuring time is the simulated one; the profile by piston position is simulated
too, since that is what the rig's inverter is driven by. Over the measuring window, where an
optimised profile drives the gas columns hardest, the dp series of the two grids are compared
sample by sample (a grid check on the dynamics, which the measuring time alone would not see).

(The verification of the plant model is :class:`fcopt.studies.verification.ModelVerificationReport`.)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fcopt.design.runs import RigSimulations
from fcopt.problem import Problem
from fcopt.simulate import SimulationOptions, SimulationResult, VoltageProfile
from fcopt.simulate.series import SeriesDifference, series_difference


@dataclass(frozen=True)
class VerificationRun:
    """One re-simulation of the optimal profile."""

    label: str
    cells_per_volume: int
    rtol: float
    schedule: str
    measuring_time_s: float
    max_abs_dp_window_pa: float
    window_start_s: float
    window_end_s: float


@dataclass(frozen=True)
class VerificationReport:
    """All re-simulations and the verdict.

    Attributes
    ----------
    runs : every re-simulation.
    measuring_time_s : the verified measuring time (problem grid, profile by time).
    spread : largest relative difference of the measuring times among the runs.
    verified : the spread is within ``tolerance`` and, if a prediction was given, the
        prediction agrees within it too.
    predicted_measuring_time_s : what the optimiser predicted (nan for shooting).
    tolerance : relative agreement required (1 %).
    message : why it failed, empty if verified.
    grid_dp_difference_window_pa : largest |dp(problem grid) - dp(finer grid)| over the
        window of the problem grid's run (profile by time), on the problem grid's samples.
    grid_dp_difference_time_s : where it occurs.
    """

    runs: tuple[VerificationRun, ...]
    measuring_time_s: float
    spread: float
    verified: bool
    predicted_measuring_time_s: float
    tolerance: float
    message: str
    grid_dp_difference_window_pa: float = float("nan")
    grid_dp_difference_time_s: float = float("nan")


def position_profile(result: SimulationResult, max_knots: int = 400) -> VoltageProfile:
    """The simulated voltage as a function of piston position (the rig's inverter input).

    Knots at the simulation's output samples where the piston has moved on (strictly rising
    s), thinned to at most ``max_knots`` while keeping every sample where the voltage bends.
    """
    tr = result.trajectory
    s = tr["s_m"]
    u = tr["u_v"]
    keep = [0]
    for k in range(1, s.size):
        if s[k] > s[keep[-1]] + 1e-9:
            keep.append(k)
    s_k, u_k = s[keep], u[keep]
    if s_k.size > max_knots:
        # keep the bends: second differences of U against s, plus an even spread
        bend = np.zeros(s_k.size)
        bend[1:-1] = np.abs(np.diff(u_k, 2))
        n_bends = max_knots // 2
        idx = set(np.argsort(bend)[-n_bends:].tolist())
        idx |= set(np.linspace(0, s_k.size - 1, max_knots - n_bends).astype(int).tolist())
        idx = sorted(idx)
        s_k, u_k = s_k[idx], u_k[idx]
    return VoltageProfile(by="position", knots=tuple(float(v) for v in s_k), voltages_v=tuple(float(v) for v in u_k))


def verify_profile(problem: Problem, profile_time: VoltageProfile, *, runs: RigSimulations | None = None,
                   predicted_measuring_time_s: float = float("nan"),
                   between_nodes_dp_pa: float = float("nan"), fine_cells: int | None = None,
                   fine_rtol: float = 1e-8, tolerance: float = 0.01) -> tuple[VerificationReport, SimulationResult,
                                                                              VoltageProfile]:
    """Re-simulate a time profile on the problem grid and on a finer grid; also by position.

    ``predicted_measuring_time_s`` and ``between_nodes_dp_pa`` (the optimiser's measuring time
    and largest |dp| between collocation nodes) must agree with the simulation: within
    ``tolerance`` relative, and within dp_max + 0.5 Pa.

    Returns the report, the simulation on the problem grid (the reported trajectory) and the
    profile by position derived from it.
    """
    runs = runs or RigSimulations(problem)
    nominal = runs.run(profile_time)
    # a profile by position (the leak-balancing ramp) is checked the same way
    by = getattr(profile_time, "by", "time")
    records = [_record(f"problem grid, profile by {by}", nominal, problem.grid.cells_per_volume,
                       runs.options.rtol, by)]
    prof_pos = position_profile(nominal)
    by_pos = runs.run(prof_pos)
    records.append(_record("problem grid, profile by position", by_pos, problem.grid.cells_per_volume,
                           runs.options.rtol, "position"))
    cells = fine_cells or 2 * problem.grid.cells_per_volume
    fine_opts = replace(SimulationOptions.from_problem(problem), rtol=fine_rtol, atol=min(runs.options.atol, 1e-5))
    fine = RigSimulations(problem, cells_per_volume=cells, options=fine_opts).run(profile_time)
    records.append(_record(f"{cells} cells, rtol {fine_rtol:g}, profile by {by}", fine, cells, fine_rtol, by))
    w = nominal.window
    grid_dp = (series_difference(nominal.trajectory, fine.trajectory, "dp_pa", t_from_s=w.start_s, t_to_s=w.end_s)
               if w.duration_s > 0 else SeriesDifference(float("nan"), float("nan"), float("nan")))
    times = np.array([r.measuring_time_s for r in records])
    t_ref = records[0].measuring_time_s
    spread = float((times.max() - times.min()) / max(t_ref, 1e-12))
    problems = []
    if spread > tolerance:
        worst = records[int(np.argmax(np.abs(times - t_ref)))]
        problems.append(f"re-simulations disagree by {100 * spread:.2f} % (> {100 * tolerance:g} %): "
                        f"{worst.label} gives {worst.measuring_time_s:.4f} s against {t_ref:.4f} s")
    if np.isfinite(predicted_measuring_time_s):
        rel = abs(predicted_measuring_time_s - t_ref) / max(t_ref, 1e-12)
        if rel > tolerance:
            problems.append(f"optimiser predicted {predicted_measuring_time_s:.4f} s, simulation gives {t_ref:.4f} s "
                            f"({100 * rel:.2f} % > {100 * tolerance:g} %)")
    if t_ref <= 0:
        problems.append("the profile never holds the band in simulation")
    if np.isfinite(between_nodes_dp_pa) and between_nodes_dp_pa > problem.limits.dp_max_pa + 0.5:
        problems.append(f"between collocation nodes |dp| reaches {between_nodes_dp_pa:.2f} Pa "
                        f"(> dp_max + 0.5 Pa)")
    report = VerificationReport(runs=tuple(records), measuring_time_s=t_ref, spread=spread,
                                verified=not problems, predicted_measuring_time_s=float(predicted_measuring_time_s),
                                tolerance=tolerance, message="; ".join(problems),
                                grid_dp_difference_window_pa=grid_dp.max_abs,
                                grid_dp_difference_time_s=grid_dp.time_of_max_s)
    return report, nominal, prof_pos


def _record(label, res: SimulationResult, cells, rtol, schedule) -> VerificationRun:
    w = res.window
    return VerificationRun(label=label, cells_per_volume=cells, rtol=rtol, schedule=schedule,
                           measuring_time_s=w.duration_s, max_abs_dp_window_pa=w.max_abs_dp_pa,
                           window_start_s=w.start_s, window_end_s=w.end_s)
