"""All studies of a model verification: running them, the report object, its Markdown."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from fcopt.errors import InputError
from fcopt.plant import build_plant
from fcopt.problem import Problem
from fcopt.results import json_safe, provenance
from fcopt.studies.verification.numerics import (PERTURBATIONS, grid_study, initial_state_study, pipe_grid_study,
                                                 settings_study, solver_study, tolerance_study)
from fcopt.studies.verification.paper import flow_study, law_study, rise_time_study, voltage_study
from fcopt.studies.verification.plan import VerificationPlan
from fcopt.studies.verification.records import Check, RunFigures, Study
from fcopt.studies.verification.runner import SimulationRunner, VerificationProgress

#: A study: ``study(problem, plan=None, runner=None) -> Study``.
StudyFunction = Callable[[Problem, "VerificationPlan | None", "SimulationRunner | None"], Study]

#: The studies, in the order of the report.
STUDIES: tuple[tuple[str, StudyFunction], ...] = (
    ("tolerance", tolerance_study), ("grid", grid_study), ("pipe_grid", pipe_grid_study),
    ("settings", settings_study), ("voltage", voltage_study), ("rise_time", rise_time_study),
    ("flow", flow_study), ("laws", law_study), ("initial_state", initial_state_study), ("solver", solver_study))

#: Keys of the studies, in the order of the report.
STUDY_KEYS: tuple[str, ...] = tuple(k for k, _ in STUDIES)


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
class ModelVerificationReport:
    """Every study of a verification of the plant model, its verdicts and where it came from.

    (The verification of an optimal profile is :class:`fcopt.design.verification.VerificationReport`.)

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

    def markdown(self, figures: Mapping[str, Sequence[str]] | None = None, *, heading_level: int = 1) -> str:
        """The readable report (``verification.md``).

        ``figures`` maps a study key to the image files drawn for it (linked under its table);
        ``heading_level`` is the level of the title (sections one below it).
        """
        return _markdown(self, figures or {}, heading_level)


def run_verification(problem: Problem, *, quick: bool = False, plan: VerificationPlan | None = None,
                     studies: Sequence[str] | None = None,
                     progress: VerificationProgress | None = None) -> ModelVerificationReport:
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
    keys = list(STUDY_KEYS) if studies is None else list(studies)
    known = dict(STUDIES)
    for k in keys:
        if k not in known:
            raise InputError(f"verification: unknown study {k!r}; known: {', '.join(known)}")
    t0 = time.perf_counter()
    runner = SimulationRunner(problem, plants=(build_plant(problem),), progress=progress,
                              total=sum(planned_runs(problem, plan, k) for k in keys))
    done = tuple(known[k](problem, plan, runner) for k in keys)
    return ModelVerificationReport(problem=problem, plan=plan, studies=done, wall_time_s=time.perf_counter() - t0)


# ---- the Markdown report --------------------------------------------------------------------------

def _f(value, fmt: str) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "–"
    return format(value, fmt)


#: Columns of each study's table: (header, attribute, format).
_T = ("T / s", "measuring_time_s", ".4f")
_DT = ("ΔT / T", "measuring_time_change", ".2e")
_STEPS = ("steps", "n_steps", "d")
_WALL = ("wall / s", "wall_time_s", ".3f")
_COLUMNS = {
    "tolerance": (("run", "label", "s"), _T, _DT, ("rms Δdp / Pa", "rms_ddp_pa", ".3g"),
                  ("max Δv / (m/s)", "max_dv_m_per_s", ".2e"), _STEPS, _WALL),
    "grid": (("run", "label", "s"), _T, _DT, ("rms Δdp / Pa", "rms_ddp_pa", ".3g"),
             ("max Δdp / Pa", "max_ddp_pa", ".3g"), ("max Δdp transient / Pa", "max_ddp_transient_pa", ".3g"),
             ("rms Δv / (m/s)", "rms_dv_m_per_s", ".2e"), _STEPS, _WALL),
    "pipe_grid": (("run", "label", "s"), _T, _DT, ("rms Δdp / Pa", "rms_ddp_pa", ".3g"),
                  ("max Δdp / Pa", "max_ddp_pa", ".3g"), ("rms Δv / (m/s)", "rms_dv_m_per_s", ".2e"), _STEPS, _WALL),
    "settings": (("run", "label", "s"), _T, _DT, ("max Δdp / Pa", "max_ddp_pa", ".3g"), _STEPS, _WALL),
    "voltage": (("voltage", "label", "s"), ("start-up / s", "start_up_time_s", ".4f"),
                ("at limit in start-up", "thrust_limited_at_start_up", "s"),
                ("max a / (m/s²)", "max_acceleration_m_per_s2", ".3f"),
                ("peak v / (m/s)", "peak_velocity_m_per_s", ".4f"), ("end v / (m/s)", "end_velocity_m_per_s", ".4f"),
                ("end thrust / N", "end_thrust_n", ".2f"), ("at limit at end", "thrust_limited_at_end", "s"),
                ("T / s", "measuring_time_s", ".3f"), ("end of run / s", "stop_time_s", ".3f")),
    "rise_time": (("rise time", "label", "s"), ("start-up / s", "start_up_time_s", ".4f"),
                  ("start-up a / (m/s²)", "start_up_acceleration_m_per_s2", ".4f"),
                  ("max a / (m/s²)", "max_acceleration_m_per_s2", ".3f"),
                  ("peak v / (m/s)", "peak_velocity_m_per_s", ".4f"),
                  ("end v / (m/s)", "end_velocity_m_per_s", ".6f"), ("T / s", "measuring_time_s", ".3f"),
                  ("end of run / s", "stop_time_s", ".3f")),
    "flow": (("flow", "label", "s"), ("mean dp / Pa", "mean_dp_pa", ".1f"), ("valve opened", "valve_opened", "s"),
             ("end v / (m/s)", "end_velocity_m_per_s", ".4f"), ("T / s", "measuring_time_s", ".3f")),
    "laws": (("change", "label", "s"), _T, _DT, ("window from / s", "window_start_s", ".3f"),
             ("window to / s", "window_end_s", ".3f"), ("limited by", "window_limited_by", "s"),
             ("leak / swept", "leak_fraction_window", ".2e"), ("max Δdp / Pa", "max_ddp_pa", ".3g")),
    "initial_state": (("start", "label", "s"), _T, _DT, ("max Δv late / (m/s)", "max_dv_m_per_s", ".2e"),
                      ("max Δdp late / Pa", "max_ddp_pa", ".3g"), ("settled at / s", "settling_time_s", ".3f")),
    "solver": (("integrator", "label", "s"), _T, _DT, ("max Δdp / Pa", "max_ddp_pa", ".3g"),
               ("max Δv / (m/s)", "max_dv_m_per_s", ".2e"), _WALL),
}


def _cell(run: RunFigures, attr: str, fmt: str) -> str:
    value = getattr(run, attr)
    if attr == "label" and run.error:
        return f"{value} (failed: {run.error})"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return _f(value, fmt)


def _markdown(report: ModelVerificationReport, figures: Mapping[str, Sequence[str]], level: int) -> str:
    prob = report.problem
    sim = prob.simulation
    h1, h2 = "#" * level, "#" * (level + 1)
    lines = [f"{h1} Verification of the plant model: {prob.name}", "",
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
             f"{h2} Checks", "", "| check | value | limit | result |", "| --- | --- | --- | --- |"]
    for c in report.checks:
        verdict = "pass" if c.passed else "**FAIL**"
        lines.append(f"| {c.name} | {_f(c.value, '.3g')} | {_f(c.limit, '.3g')} | {verdict} |")
    lines.append("")
    for s in report.studies:
        lines += [f"{h2} {s.title}", ""]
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
        if s.checks:
            lines.append("")
        for name in figures.get(s.key, ()):
            lines += [f"![{s.title}]({name})", ""]
    return "\n".join(lines)


__all__ = ["ModelVerificationReport", "STUDIES", "STUDY_KEYS", "StudyFunction", "planned_runs", "run_verification"]
