"""Studies of the numerics: integrator tolerance, grids, integrator settings, initial states, a second integrator.

Every study has the signature ``study(problem, plan=None, runner=None) -> Study``: ``plan``
defaults to :meth:`VerificationPlan.for_problem`, ``runner`` to a new
:class:`SimulationRunner` of the problem (pass one to share built plants and progress).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from fcopt.errors import FcoptError, InputError
from fcopt.plant import InitialState, Plant, steady_initial_state
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, SimulationOptions
from fcopt.studies.verification.plan import VerificationPlan
from fcopt.studies.verification.records import Study, compared, figures_of, make_check
from fcopt.studies.verification.replay import radau_replay
from fcopt.studies.verification.runner import SimulationRunner
from fcopt.simulate.series import series_difference


def prepared(problem: Problem, plan: VerificationPlan | None,
             runner: SimulationRunner | None) -> tuple[VerificationPlan, SimulationRunner]:
    """The plan and runner a study uses (defaults for the problem)."""
    return plan or VerificationPlan.for_problem(problem), runner or SimulationRunner(problem)


def _fmt_rtol(r: float) -> str:
    return f"rtol {r:.0e}"


def _atol_per_rtol(problem: Problem) -> float:
    return problem.simulation.atol / problem.simulation.rtol


# ---- integrator tolerance ------------------------------------------------------------------------

def tolerance_study(problem: Problem, plan: VerificationPlan | None = None,
                    runner: SimulationRunner | None = None) -> Study:
    """Measuring time and dp/v series over the tolerance sequence (atol scaled with rtol)."""
    plan, runner = prepared(problem, plan, runner)
    ratio = _atol_per_rtol(problem)
    rtols = sorted(set(plan.rtols) | {problem.simulation.rtol, plan.reference_rtol}, reverse=True)
    outcomes = [runner.simulate(_fmt_rtol(r), problem,
                                options=SimulationOptions.from_problem(problem, rtol=r, atol=ratio * r))
                for r in rtols]
    ref = outcomes[-1]
    figs = [compared(figures_of(o, r), o, ref) for r, o in zip(rtols, outcomes, strict=True)]
    by_rtol = dict(zip(rtols, outcomes, strict=True))
    own, reference = by_rtol[problem.simulation.rtol], by_rtol[plan.reference_rtol]
    change = (abs(own.window.duration_s - reference.window.duration_s) / reference.window.duration_s
              if own.ok and reference.ok and reference.window.duration_s > 0 else float("nan"))
    checks = (make_check("tolerance", f"{_fmt_rtol(problem.simulation.rtol)} vs {_fmt_rtol(plan.reference_rtol)}",
                         f"|T({problem.simulation.rtol:.0e}) - T({plan.reference_rtol:.0e})| / "
                         f"T({plan.reference_rtol:.0e}) < {plan.tolerance_limit:.1%}: the problem's tolerance fixes "
                         "the measuring time", change, plan.tolerance_limit, change < plan.tolerance_limit),)
    grid = problem.grid
    notes = (f"atol = {ratio:g} x rtol on the scaled states (1 scaled unit ~ 100 Pa, 1 K, the nominal mass flow),"
             f" so the problem's pair rtol {problem.simulation.rtol:g} / atol {problem.simulation.atol:g} is one"
             " point of the sequence",
             f"reference: the tightest run ({_fmt_rtol(rtols[-1])}); BDF order {problem.simulation.max_order}, "
             f"output step {problem.simulation.output_step_s:g} s, {grid.cells_per_volume} + {grid.cells_pipe} cells")
    return Study(key="tolerance", title="Integrator tolerance", parameter="rtol (atol scaled alike)",
                 runs=tuple(figs), reference=_fmt_rtol(rtols[-1]), checks=checks, notes=notes,
                 outcomes=tuple(outcomes))


# ---- grids -----------------------------------------------------------------------------------------

def _grid(problem: Problem, key: str, cells: Sequence[int], own: int, plan: VerificationPlan,
          runner: SimulationRunner, what: str) -> Study:
    grid_key = "grid.cells_per_volume" if key == "grid" else "grid.cells_pipe"
    rtol = min(plan.grid_rtol, problem.simulation.rtol)
    base = problem.replace(**{"simulation.rtol": rtol, "simulation.atol": _atol_per_rtol(problem) * rtol})
    cells = sorted(set(cells) | {own})
    outcomes = [runner.simulate(f"{n} cells", base.replace(**{grid_key: n})) for n in cells]
    ref = outcomes[-1]
    a, b = plan.transient_window_s
    figs = []
    for n, o in zip(cells, outcomes, strict=True):
        fig = compared(figures_of(o, n), o, ref)
        if o.ok and ref.ok:
            # the measuring time of a constant voltage is set by a quasi-static balance, the same on
            # every grid: the transient after the valve closes is what tests the gas columns
            transient = series_difference(ref.trajectory, o.trajectory, "dp_pa", t_from_s=a, t_to_s=b).max_abs
            fig = replace(fig, max_ddp_transient_pa=transient)
        figs.append(fig)
    finest = cells[-1]
    own_fig = figs[cells.index(own)]
    change = 0.0 if own == finest and not own_fig.error else abs(own_fig.measuring_time_change)
    checks = [make_check(key, f"{own} vs {finest} cells", f"|T({own}) - T({finest})| / T({finest}) < "
                         f"{plan.grid_limit:.0%}: the problem's grid fixes the measuring time", change, plan.grid_limit,
                         change < plan.grid_limit)]
    if key == "grid":
        own_err = 0.0 if own == finest and not own_fig.error else own_fig.max_ddp_transient_pa
        checks.append(make_check(
            key, f"dp transient on {own} cells",
            f"max |dp - dp({finest} cells)| over {a:g}-{b:g} s (the start-up transient, where the gas columns "
            f"matter) < {plan.transient_dp_limit_pa:g} Pa on the problem's grid; by grid: "
            + ", ".join(f"{n} cells {f.max_ddp_transient_pa:.3g} Pa" for n, f in zip(cells[:-1], figs[:-1], strict=True)),
            own_err, plan.transient_dp_limit_pa, own_err < plan.transient_dp_limit_pa))
    coarse = figs[:-1]
    # convergence: each refinement brings the series closer to the finest grid's (needs at
    # least two coarser grids to say anything)
    for name, attr, unit in (("dp", "rms_ddp_pa", "Pa"), ("v", "rms_dv_m_per_s", "m/s")):
        if len(coarse) < 2:
            break
        errs = [getattr(f, attr) for f in coarse]
        worst = max(errs[i + 1] / errs[i] if errs[i] > 0 else float("inf") for i in range(len(errs) - 1))
        checks.append(make_check(key, f"{name} series converge",
                                 f"rms difference of the {name} series to {finest} cells falls with every refinement "
                                 f"({', '.join(f'{e:.3g}' for e in errs)} {unit}): largest ratio of successive "
                                 "differences < 1", worst, 1.0, worst < 1.0))
    notes = (f"{what}; every run at rtol {rtol:g}, atol {_atol_per_rtol(problem) * rtol:g}: at the problem's "
             "rtol the integration error of v is as large as the discretisation error, and would hide it",
             f"reference: the finest grid ({finest} cells); series compared on its output samples over the "
             f"whole run, and over {a:g}-{b:g} s for the transient")
    return Study(key=key, title=f"Grid: {what}", parameter="cells", runs=tuple(figs), reference=f"{finest} cells",
                 checks=tuple(checks), notes=notes, outcomes=tuple(outcomes))


def grid_study(problem: Problem, plan: VerificationPlan | None = None, runner: SimulationRunner | None = None) -> Study:
    """Cells per cylinder volume (4 .. 32): measuring time, series and the transient against the finest grid."""
    plan, runner = prepared(problem, plan, runner)
    return _grid(problem, "grid", plan.cells_per_volume, problem.grid.cells_per_volume, plan, runner,
                 f"cells per cylinder volume ({problem.grid.cells_pipe} pipe cells)")


def pipe_grid_study(problem: Problem, plan: VerificationPlan | None = None,
                    runner: SimulationRunner | None = None) -> Study:
    """Cells of the feed pipe (2 .. 16): measuring time and series against the finest grid."""
    plan, runner = prepared(problem, plan, runner)
    return _grid(problem, "pipe_grid", plan.cells_pipe, problem.grid.cells_pipe, plan, runner,
                 f"feed-pipe cells ({problem.grid.cells_per_volume} cells per cylinder volume)")


# ---- integrator settings on finer grids ------------------------------------------------------------

def settings_study(problem: Problem, plan: VerificationPlan | None = None,
                   runner: SimulationRunner | None = None) -> Study:
    """The problem's tolerance on 8 .. 32 cells: output steps, atol and BDF order, with timings.

    Reference of each grid: the problem's settings on that grid. The BDF-order-5 rows are
    information (what CVODES does by default), not checks.
    """
    plan, runner = prepared(problem, plan, runner)
    sim = problem.simulation
    other_order = 5 if sim.max_order != 5 else 2
    figs, outcomes, checks = [], [], []
    for n in plan.settings_cells:
        prob_n = problem.replace(**{"grid.cells_per_volume": n})
        cases = [(f"{n} cells, problem's settings", {})]
        cases += [(f"{n} cells, output step {h:g} s", {"output_step_s": h})
                  for h in plan.settings_output_steps_s if h != sim.output_step_s]
        cases.append((f"{n} cells, atol {sim.atol / 100:g}", {"atol": sim.atol / 100}))
        if n in plan.settings_high_order_cells:
            cases.append((f"{n} cells, BDF order {other_order}", {"max_order": other_order}))
        grid_runs = [runner.simulate(label, prob_n, options=SimulationOptions.from_problem(prob_n, **change))
                     for label, change in cases]
        grid_figs = [compared(figures_of(o, n), o, grid_runs[0]) for o in grid_runs]
        figs += grid_figs
        outcomes += grid_runs
        # the spread over the output steps (the problem's settings included); nan if a run failed
        times = np.array([f.measuring_time_s for (_, change), f in zip(cases, grid_figs, strict=True)
                          if set(change) <= {"output_step_s"}])
        spread = float((times.max() - times.min()) / times.max()) if np.all(times > 0) else float("nan")
        listed = ", ".join(f"{h:g}" for h in sorted({sim.output_step_s, *plan.settings_output_steps_s}))
        checks.append(make_check("settings", f"output steps on {n} cells",
                                 f"measuring times over output steps {listed} s (BDF order {sim.max_order}) agree: "
                                 f"relative spread < {plan.settings_limit:.1%}",
                                 spread, plan.settings_limit, spread < plan.settings_limit))
    notes = (f"problem's settings: rtol {sim.rtol:g}, atol {sim.atol:g}, BDF order {sim.max_order}, output step "
             f"{sim.output_step_s:g} s; each row changes one of them",
             "the output step matters through the interpolated window edges, event detection at output samples "
             "and the integrator's restarts after a fixed number of outputs",
             f"BDF order {other_order} rows are information: orders 3-5 are not A-stable, and the lightly damped "
             "acoustic modes of the gas columns then ring by 100-200 Pa")
    return Study(key="settings", title="Integrator settings on finer grids", parameter="settings",
                 runs=tuple(figs), reference="problem's settings on each grid", checks=tuple(checks), notes=notes,
                 outcomes=tuple(outcomes))


# ---- initial-state independence --------------------------------------------------------------------

#: The perturbed starts of the initial-state study.
PERTURBATIONS: tuple[str, ...] = ("gas +50 Pa in volume 1, +1 K everywhere", "gas -50 Pa in volume 2",
                                  "check valve closed", "initial velocity +0.05 m/s", "initial velocity -0.02 m/s")


def perturbed_start(plant: Plant, p: np.ndarray, initial: InitialState, kind: str) -> InitialState:
    """A start that differs from the steady one in a stated way (scaled states: 1 ~ 100 Pa, 1 K)."""
    x = initial.x.copy()
    valve = initial.valve_open
    names = plant.state_names
    if kind == PERTURBATIONS[0]:
        for i, n in enumerate(names):
            if n.startswith("rho_1"):
                x[i] += 0.5
            if n.startswith("T_"):
                x[i] += 1.0
    elif kind == PERTURBATIONS[1]:
        for i, n in enumerate(names):
            if n.startswith("rho_2"):
                x[i] -= 0.5
    elif kind == PERTURBATIONS[2]:
        x[plant.index["valve"]] = 0.0
        valve = 0.0
    elif kind == PERTURBATIONS[3]:
        x[plant.index["v"]] += 0.05 / plant.states[plant.index["v"]].scale
    elif kind == PERTURBATIONS[4]:
        x[plant.index["v"]] -= 0.02 / plant.states[plant.index["v"]].scale
    else:
        raise InputError(f"initial-state study: unknown perturbation {kind!r}")
    return InitialState(x=x, valve_open=valve, dp_pa=float(plant.dp(x, p)), residual=float("nan"))


def initial_state_study(problem: Problem, plan: VerificationPlan | None = None,
                        runner: SimulationRunner | None = None) -> Study:
    """Perturbed starts converge to the motion from the steady start."""
    plan, runner = prepared(problem, plan, runner)
    label = "steady start"
    try:
        plant = runner.plant()
        p = plant.parameters(problem)
        steady = steady_initial_state(plant, p, s0_m=problem.cylinder.start_position_m)
    except FcoptError as exc:
        outcomes = [runner.skipped(label, f"{type(exc).__name__}: {exc}")]
        outcomes += [runner.skipped(kind, "no steady start to perturb") for kind in PERTURBATIONS]
    else:
        outcomes = [runner.simulate(label, problem, initial=steady)]
        outcomes += [runner.simulate(kind, problem, initial=perturbed_start(plant, p, steady, kind))
                     for kind in PERTURBATIONS]
    ref = outcomes[0]
    figs = [figures_of(ref, float("nan"))]
    figs += [compared(figures_of(o, float("nan")), o, ref, t_from_s=plan.settle_after_s,
                      settle_bound=plan.settle_bound_m_per_s) for o in outcomes[1:]]
    worst_v = max((f.max_dv_m_per_s for f in figs[1:]), default=float("nan"))
    worst_t = max((abs(f.measuring_time_change) for f in figs[1:]), default=float("nan"))
    if any(f.error for f in figs):
        worst_v = worst_t = float("nan")
    ts = plan.settle_after_s
    checks = (
        make_check("initial_state", "velocity converges",
                   f"after {ts:g} s every perturbed start is within {plan.settle_bound_m_per_s:g} m/s of the steady "
                   f"start's velocity (0.3 % of the gas velocity); largest |dv| after {ts:g} s",
                   worst_v, plan.settle_bound_m_per_s, worst_v < plan.settle_bound_m_per_s),
        make_check("initial_state", "same measuring time",
                   f"measuring times within {plan.initial_limit:.1%} of the steady start's; largest relative "
                   "difference", worst_t, plan.initial_limit, worst_t < plan.initial_limit),
    )
    notes = ("reference: the steady held-piston start (root of the plant's right-hand side); the perturbations act "
             "at t = 0 on the scaled states",
             f"max |dv|, |ddp| are taken over t >= {ts:g} s; settling time: from when |dv| stays below "
             f"{plan.settle_bound_m_per_s:g} m/s")
    return Study(key="initial_state", title="Initial-state independence", parameter="start",
                 runs=tuple(figs), reference=label, checks=checks, notes=notes, outcomes=tuple(outcomes))


# ---- an independent integrator ---------------------------------------------------------------------

def solver_study(problem: Problem, plan: VerificationPlan | None = None,
                 runner: SimulationRunner | None = None) -> Study:
    """CVODES (BDF, order 2) against scipy's Radau IIA (order 5) at the same tolerances."""
    plan, runner = prepared(problem, plan, runner)
    ref = runner.simulate("CVODES BDF", problem)
    label = "scipy Radau IIA"
    if ref.ok:
        radau = runner.attempt(label, lambda: radau_replay(problem, runner.plant(), ConstantVoltage(
            problem.baseline.voltage_v), ref.result))
    else:
        radau = runner.skipped(label, ref.error)
    figs = (figures_of(ref, float("nan")), compared(figures_of(radau, float("nan")), radau, ref))
    change = abs(figs[1].measuring_time_change)
    checks = (make_check("solver", "CVODES vs scipy Radau",
                         f"|T(Radau) - T(CVODES)| / T(CVODES) < {plan.solver_limit:.1%} (paper §4: 'other solvers do "
                         "not change the model trajectory')", change, plan.solver_limit, change < plan.solver_limit),)
    sim = problem.simulation
    notes = (f"both at rtol {sim.rtol:g}, atol {sim.atol:g} on the same CasADi right-hand side (plant.f); Radau "
             "gets the exact Jacobian",
             "Radau replays the CVODES run's valve events (the target is fixed between them), so both integrate the "
             "same piecewise-smooth ODE")
    return Study(key="solver", title="Independent integrator", parameter="integrator", runs=figs,
                 reference="CVODES BDF", checks=checks, notes=notes, outcomes=(ref, radau))


__all__ = ["PERTURBATIONS", "grid_study", "initial_state_study", "perturbed_start", "pipe_grid_study", "prepared",
           "settings_study", "solver_study", "tolerance_study"]
