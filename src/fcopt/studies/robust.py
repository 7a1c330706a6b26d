"""`fcopt optimize --robust`: the robust profile, its Monte Carlo check and the dp loop beside it.

Steps: the nominal optimum (:func:`fcopt.design.optimize.optimize_problem`), the scenario set
(:func:`fcopt.design.robust.choose_scenarios`, screened with the nominal optimum), the robust
optimum (:func:`fcopt.design.robust.robust_optimum`), the dp loop on the nominal optimum by
position with its gains tuned on training rigs (:func:`fcopt.design.feedback.tune_gains`), the
leak-balancing ramp on the nominal optimum by position (:mod:`fcopt.design.ramp`), then the
Monte Carlo over the drawn rigs (:mod:`fcopt.studies.montecarlo`) of the nominal optimum, the
robust optimum (each by time and by position), the best constant voltage, the loop and the
ramp. The loop's gains and the ramp are chosen by simulation on training rigs drawn with
seed + 1; the Monte Carlo that judges them (seed) did not choose them.

Acceptance (``[robust]``): a robust profile by position (the inverter's input) must reach a
5th percentile of ``target_p5_gain`` x the best constant voltage's and a nominal measuring time
of ``target_nominal_share`` x the nominal optimum's: the multi-scenario optimum, or the ramp
if it is verified. When it misses, the frontier (nominal T
against the 5th percentile over robustness levels, the scenario spread scaled) shows what is
reachable.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from fcopt.design.feedback import GainTuning, tune_gains
from fcopt.design.optimize import DesignResult, optimize_problem
from fcopt.design.ramp import RampDesign, design_ramp
from fcopt.design.verification import VerificationReport, verify_profile
from fcopt.design.robust import RobustResult, choose_scenarios, robust_optimum, scaled_set
from fcopt.errors import InfeasibleError
from fcopt.design.collocation import check_options
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, write_voltage_profile
from fcopt.studies.cases import Case
from fcopt.studies.engine import StudyEngine
from fcopt.studies.montecarlo import MonteCarloResult, draw_rigs, feedback_task, monte_carlo
from fcopt.studies.tasks import SimulateTask

Progress = Callable[[str, dict], None]

#: Default robustness levels of the frontier, as multiples of the scenario spread (the main
#: result is level 1; the nominal optimum is level 0).
FRONTIER_LEVELS = (0.25, 0.5, 1.5)

#: Training rigs of the dp loop's gains (drawn with the Monte Carlo's seed + 1, as the ramp's).
LOOP_TRAINING_DRAWS = 40

#: Labels of the Monte Carlo schedules, in report order.
LABELS = ("nominal_time", "nominal_position", "robust_time", "robust_position", "best_constant", "feedback",
          "ramp_position")

#: Training rigs of the leak-balancing ramp (drawn with the Monte Carlo's seed + 1).
RAMP_TRAINING_DRAWS = 40

#: The ramp keeps the nominal rig above (target_nominal_share + this) x the nominal optimum.
RAMP_FLOOR_MARGIN = 0.02


@dataclass(frozen=True)
class Targets:
    """The acceptance figures of one robust profile (one replay)."""

    replay: str
    p5_s: float
    best_constant_p5_s: float
    p5_gain: float
    nominal_measuring_time_s: float
    nominal_optimum_s: float
    nominal_share: float
    target_p5_gain: float
    target_nominal_share: float

    @property
    def met(self) -> bool:
        # a p5 of 0 meets no gain target, whatever the best constant's: where both are 0 (e.g.
        # 30 % of the drawn rigs cannot start) their ratio says nothing
        return (self.p5_s > 0 and self.p5_gain >= self.target_p5_gain
                and self.nominal_share >= self.target_nominal_share)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"met": self.met}


def _targets(problem: Problem, nominal: DesignResult, mc: MonteCarloResult, replay: str, label: str,
             t_nom: float) -> Targets:
    best_p5 = mc.get("best_constant").p5
    p5 = mc.get(label).p5
    gain = p5 / best_p5 if best_p5 > 0 else (float("inf") if p5 > 0 else float("nan"))
    return Targets(replay, p5, best_p5, gain, t_nom, nominal.measuring_time_s, t_nom / nominal.measuring_time_s,
                   problem.robust.target_p5_gain, problem.robust.target_nominal_share)


def targets(problem: Problem, nominal: DesignResult, robust: RobustResult, mc: MonteCarloResult) -> tuple[Targets, ...]:
    """The acceptance figures of the multi-scenario optimum by position (what decides) and by time."""
    return (_targets(problem, nominal, mc, "position", "robust_position", robust.checks[0].measuring_time_by_position_s),
            _targets(problem, nominal, mc, "time", "robust_time", robust.checks[0].measuring_time_by_time_s))


@dataclass(frozen=True)
class RampCheck:
    """The leak-balancing ramp: its design, its verification on the nominal rig, its targets."""

    design: RampDesign
    verification: VerificationReport
    targets: Targets

    @property
    def met(self) -> bool:
        return self.verification.verified and self.targets.met

    def summary(self) -> dict:
        return self.design.summary() | {"verified": self.verification.verified,
                                        "verification": self.verification.message,
                                        "targets": self.targets.to_dict(), "targets_met": self.met}


@dataclass(frozen=True)
class FrontierPoint:
    """One robustness level: the profile's nominal T against its Monte Carlo 5th percentile."""

    level: float
    spread: float
    nominal_measuring_time_s: float
    p5_position_s: float
    p5_time_s: float
    verified: bool
    message: str = ""


@dataclass(frozen=True)
class RobustReport:
    """Everything ``fcopt optimize --robust`` reports."""

    problem: Problem
    nominal: DesignResult
    robust: RobustResult
    tuning: GainTuning
    montecarlo: MonteCarloResult
    targets: tuple[Targets, ...]
    frontier: tuple[FrontierPoint, ...]
    wall_time_s: float
    ramp: RampCheck | None = None

    @property
    def met(self) -> bool:
        """The targets hold for a profile by position (the inverter's input): the multi-scenario
        optimum's, or the verified ramp's."""
        return self.targets[0].met or (self.ramp is not None and self.ramp.met)

    @property
    def status(self) -> str:
        if not self.robust.verified:
            return "not verified"
        return "targets met" if self.met else "targets missed"

    @property
    def loop_training_rigs(self) -> int:
        """Drawn rigs the dp loop's gains were tuned on (the nominal rig not counted)."""
        return len(self.tuning.table[0]["measuring_time_s"]) - 1

    def summary(self) -> dict:
        from fcopt.results import provenance

        return {"command": "optimize --robust", "problem": self.problem.name, "status": self.status,
                "verified": self.robust.verified, "targets_met": self.met,
                "targets": [t.to_dict() for t in self.targets],
                "nominal_optimum_measuring_time_s": self.nominal.measuring_time_s,
                "best_constant_voltage_v": self.nominal.best_constant.voltage_v,
                "robust": self.robust.summary(), "feedback": self.tuning.to_dict() | {
                    "feedforward": "nominal optimum by position", "n_training_rigs": self.loop_training_rigs,
                    "dp_noise_pa": self.problem.feedback.dp_noise_pa,
                    "dp_sample_time_s": self.problem.feedback.dp_sample_time_s,
                    "inverter_delay_s": self.problem.feedback.inverter_delay_s,
                    "max_correction_v": self.problem.feedback.max_correction_v},
                "montecarlo": self.montecarlo.summary(),
                "ramp": self.ramp.summary() if self.ramp is not None else None,
                "frontier": [dataclasses.asdict(p) for p in self.frontier],
                "uncertainty": self.problem.uncertainty.to_dict(),
                "provenance": provenance(self.problem, solver=self.robust.solver.get("settings", {}),
                                         discretisation=self.robust.solver.get("discretisation", {}),
                                         wall_time_s=self.wall_time_s)}

    def write(self, out_dir: Path, run: str = "") -> None:
        """The nominal optimum's files, the robust profiles, montecarlo.csv and robust.json."""
        from fcopt.results import csv_header, write_csv, write_json

        out_dir = Path(out_dir)
        self.nominal.write(out_dir, run=run)
        r = self.robust
        verdict = "verified" if r.verified else "NOT VERIFIED"
        line = (f"robust profile: common window {r.predicted_measuring_time_s:.4f} s over "
                f"{len(r.scenarios.scenarios)} scenarios, nominal rig {r.nominal_measuring_time_s:.4f} s ({verdict})")
        header = lambda *lines: csv_header(self.problem, "optimize --robust", run=run, lines=lines)  # noqa: E731
        write_voltage_profile(out_dir / "profile_robust_time.csv", r.profile_time,
                              comments=header("the robust control voltage by time since release", line))
        write_voltage_profile(out_dir / "profile_robust_position.csv", r.profile_position,
                              comments=header("the robust control voltage by piston position: the inverter's input",
                                              line))
        if self.ramp is not None:
            d = self.ramp.design
            write_voltage_profile(out_dir / "profile_ramp_position.csv", d.profile_position, comments=header(
                "the nominal optimum by piston position with the leak-balancing ramp: the inverter's input",
                f"ramp: {1e3 * d.ramp.start_offset_v:+.1f} mV up to s = {d.ramp.ramp_start_m:.3f} m, linear to "
                f"{1e3 * d.ramp.end_offset_v:+.1f} mV at s = {d.ramp.ramp_end_m:.3f} m, from s = {d.ramp.from_m:.3f} m; "
                f"nominal rig {d.nominal_measuring_time_s:.4f} s "
                f"({'verified' if self.ramp.verification.verified else 'NOT VERIFIED'})"))
        mc = self.montecarlo
        write_csv(out_dir / "montecarlo.csv", mc.table(),
                  comments=header(f"Monte Carlo: {len(mc.draws.cases)} rigs drawn from [uncertainty], seed "
                                  f"{mc.draws.seed}; T_<schedule>_s is the measuring time on the problem's grid "
                                  "(0: no valid window or the run failed)"))
        write_json(out_dir / "robust.json", self.summary())


def _level_message(r: RobustResult) -> str:
    """A level's note: where its profile is an unconverged iterate, that; then its verification's."""
    kept = r.solver.get("accepted_iterate")
    note = (f"IPOPT stopped ({kept['ipopt_status']}); its best feasible iterate (iteration {kept['iteration']}), "
            f"checked by simulation like an optimum" if kept else "")
    return "; ".join(t for t in (note, r.message) if t)


def solve_levels(levels: Sequence[float], solve: Callable[[float, RobustResult | None, Sequence], RobustResult],
                 nominal_profile) -> tuple[dict[float, RobustResult], dict[float, str]]:
    """Solve the full spread (level 1) from the starting guesses, then the other levels from it.

    ``solve(level, warm, references)`` solves one level: from ``warm`` (a result at another
    level) or, with ``warm`` None, from the starting guesses with the schedules ``references``
    among them. Level 1 comes first, so the main result does not depend on the frontier's
    levels; then the levels above 1 in ascending order and those below 1 in descending order,
    each warm-started from the last one solved on its side. A warm solve that fails is tried
    once more from the guesses, with that level's profile first among the references:
    simulated on the new rigs it is a consistent start, where the warm start carries the states
    of the other rigs (measured on prototype-116, 8 rigs: 1.25 u warm from 1 u ended in
    ``Restoration_Failed`` at a largest violation of 4e-8). A level that fails both ways ends
    its side of the chain; if level 1 fails, nothing else is solved. Returns the solved levels
    and the failure message of each failed one.
    """
    solved: dict[float, RobustResult] = {}
    failed: dict[float, str] = {}
    try:
        solved[1.0] = solve(1.0, None, [nominal_profile])
    except InfeasibleError as exc:
        return solved, {1.0: str(exc)}
    for side in (sorted(q for q in set(levels) if q > 1.0), sorted((q for q in set(levels) if q < 1.0), reverse=True)):
        warm = solved[1.0]
        for level in side:
            try:
                r = solve(level, warm, [nominal_profile])
            except InfeasibleError as exc:
                try:
                    r = solve(level, None, [warm.profile_time, nominal_profile])
                except InfeasibleError as exc2:
                    failed[level] = f"{exc}; from the guesses: {exc2}"
                    break
            solved[level] = warm = r
    return solved, failed


def robust_report(problem: Problem, engine: StudyEngine, *, n_scenarios: int = 8, n_draws: int = 200, seed: int = 0,
                  spread: float | None = None, options: dict | None = None, progress: Progress | None = None,
                  frontier_levels: Sequence[float] | None = FRONTIER_LEVELS, command: str = "",
                  nominal: DesignResult | None = None, ramp_draws: int = RAMP_TRAINING_DRAWS,
                  ramp_evaluations: int | None = None, loop_draws: int = LOOP_TRAINING_DRAWS) -> RobustReport:
    """The robust profile, checked by Monte Carlo, with the dp loop beside it (module docstring).

    The scenario directions are screened once at the full spread; the robust problem is then
    solved at the full spread from the starting guesses and for the rigs moved
    ``frontier_levels`` times as far, each level warm-started from its neighbour towards 1
    (:func:`solve_levels`; a level that fails is reported as a point of the frontier).
    Every level in ``frontier_levels`` gets its own Monte Carlo (by position and by time).
    With ``ramp_draws`` > 0 the leak-balancing ramp is designed on that many training rigs
    (seed + 1; ``ramp_evaluations`` profiles at most, default
    :data:`fcopt.design.ramp.MAX_EVALUATIONS`) and joins the Monte Carlo as ``ramp_position``.
    The dp loop acts on the nominal optimum by position from its window's start; its gains are
    tuned on ``loop_draws`` training rigs (seed + 1) and the nominal rig (:func:`_loop_tuning`).
    """
    t0 = time.perf_counter()
    say = progress or (lambda stage, info: None)
    settings = check_options(dict(options or {}))
    nominal = nominal or optimize_problem(problem, progress=say, options=options)
    base = choose_scenarios(problem, n_scenarios, nominal.profile_time, spread=spread, settings=settings, progress=say)
    frontier_levels = tuple(sorted(set(frontier_levels or ())))
    levels = sorted({1.0} | set(frontier_levels))

    def solve(level: float, warm: RobustResult | None, references: Sequence) -> RobustResult:
        sset = base if level == 1.0 else scaled_set(problem, base, level)
        start = "from the starting guesses" if warm is None else f"warm from {warm.scenarios.spread:g} u"
        say("robust", {"message": f"robustness level {level:g} (scenarios at {sset.spread:g} u), {start}"})
        return robust_optimum(problem, sset, reference_profiles=references, progress=say, options=options, warm=warm)

    solved, failed = solve_levels(levels, solve, nominal.profile_time)
    if 1.0 not in solved:
        raise InfeasibleError(f"{problem.name}: the robust problem at the full spread ({base.spread:g} u) could not be "
                              f"solved: {failed.get(1.0, 'the continuation stopped before it')}")
    robust = solved[1.0]
    scen = robust.scenarios
    # the loop's feedforward is the nominal optimum by position, not the robust profile: the loop
    # takes up each rig's offset itself, and the robust profile's sharp features (a 90 mV dip over
    # 0.1 m at 1.8 m on prototype-116) swing the meter flow once a loop acts on top of them
    # (measured on the 200 drawn rigs with the same gains: p5 4.48 s on the nominal optimum, 2.42 s
    # on the robust profile; docs/robust.md)
    s_on = nominal.simulation.window.start_position_m if nominal.simulation.window.duration_s > 0 else \
        problem.cylinder.start_position_m
    tuning = _loop_tuning(problem, engine, nominal.profile_position, s_on, loop_draws, seed, command, say)
    draws = draw_rigs(problem, n_draws, seed)
    ramp_design = ramp_verification = None
    if ramp_draws > 0:
        try:
            ramp_design, ramp_verification = _ramp(problem, engine, nominal, ramp_draws, seed + 1, ramp_evaluations,
                                                   command, say)
        except InfeasibleError as exc:
            # the ramp is a second candidate: without it the report stands on the robust optimum
            say("ramp", {"message": f"no leak-balancing ramp: {exc}"})
    u_best = nominal.best_constant.voltage_v
    g = tuning.gains
    tasks = {
        "nominal_time": ("nominal optimum, profile by time", nominal.profile_time),
        "nominal_position": ("nominal optimum, profile by position", nominal.profile_position),
        "robust_time": ("robust optimum, profile by time", robust.profile_time),
        "robust_position": ("robust optimum, profile by position", robust.profile_position),
        "best_constant": (f"best constant voltage {u_best:.3f} V", ConstantVoltage(u_best)),
        "feedback": (f"nominal optimum by position + dp PI (kp {g.kp_v_per_pa:g} V/Pa, ki {g.ki_v_per_pa_s:g} "
                     f"V/(Pa s)) from s = {s_on:.3f} m", feedback_task(nominal.profile_position, g, s_on, seed)),
    }
    if ramp_design is not None:
        tasks["ramp_position"] = ("nominal optimum by position + leak-balancing ramp", ramp_design.profile_position)
    mc = monte_carlo(problem, engine, tasks, draws, command=command,
                     stage=lambda label: say("montecarlo", {"message": f"Monte Carlo: {label}, {n_draws} rigs"}))
    tg = targets(problem, nominal, robust, mc)
    ramp = None if ramp_design is None else RampCheck(
        ramp_design, ramp_verification,
        _targets(problem, nominal, mc, "ramp position", "ramp_position", ramp_design.nominal_measuring_time_s))
    frontier = [FrontierPoint(0.0, 0.0, nominal.measuring_time_s, mc.get("nominal_position").p5,
                              mc.get("nominal_time").p5, nominal.verified),
                FrontierPoint(1.0, scen.spread, robust.checks[0].measuring_time_by_position_s,
                              mc.get("robust_position").p5, mc.get("robust_time").p5, robust.verified,
                              _level_message(robust))]
    for level in frontier_levels:
        if level == 1.0:
            continue
        if level not in solved:
            frontier.append(FrontierPoint(level, level * base.spread, float("nan"), float("nan"), float("nan"), False,
                                          failed.get(level, "not reached: the continuation stopped before it")))
            continue
        r = solved[level]
        say("frontier", {"message": f"Monte Carlo of robustness level {level:g}"})
        m = monte_carlo(problem, engine, {"robust_time": ("", r.profile_time),
                                          "robust_position": ("", r.profile_position)}, draws, command=command)
        frontier.append(FrontierPoint(level, r.scenarios.spread, r.checks[0].measuring_time_by_position_s,
                                      m.get("robust_position").p5, m.get("robust_time").p5, r.verified,
                                      _level_message(r)))
    frontier.sort(key=lambda p: p.level)
    return RobustReport(problem, nominal, robust, tuning, mc, tg, tuple(frontier), time.perf_counter() - t0, ramp)


def _loop_tuning(problem: Problem, engine: StudyEngine, feedforward, start_position_m: float, n_train: int,
                 seed: int, command: str, say: Progress) -> GainTuning:
    """The dp loop's gains on ``feedforward``, tuned on the nominal rig and ``n_train`` rigs drawn
    with ``seed`` + 1 (each with its sensor noise from ``seed``), every run through the engine.

    Drawn rigs, not the scenarios: on prototype-116's eight scenarios (at twice their spread) every
    loop kept 4.37-4.67 s on every scenario and the softest gains won (kp = ki = 1e-3), which on
    the 200 Monte Carlo rigs left 15 windows at the leak budget (p5 1.21 s; with the gains the
    training rigs chose, kp = 1e-3 V/Pa, ki = 2e-3 V/(Pa s), p5 4.48 s): the scenarios do not
    show the tail the gains decide.
    """
    times = training_times(problem, engine, n_train, seed + 1, command, "loop_training")
    say("feedback", {"message": f"tuning the dp loop on {n_train} training rigs (seed {seed + 1}) and the nominal one"})
    return tune_gains(lambda gains: times(feedback_task(feedforward, gains, start_position_m, seed)),
                      start_position_m=start_position_m, progress=say)


def training_times(problem: Problem, engine: StudyEngine, n_train: int, seed: int, command: str,
                    label: str) -> Callable[[object], np.ndarray]:
    """``task -> measuring times`` on the nominal rig and ``n_train`` rigs drawn with ``seed``,
    every run through the engine (a run that fails keeps no window: 0 s)."""
    cases = [Case.of({}, rig="nominal")] + list(draw_rigs(problem, n_train, seed).cases)

    def times(task) -> np.ndarray:
        study = engine.run(problem, cases, task, command=command, series=False,
                           definition={label: n_train, "seed": seed})
        t = study.figure("measuring_time_s")
        return np.where(np.isfinite(t), t, 0.0)

    return times


def _ramp(problem: Problem, engine: StudyEngine, nominal: DesignResult, n_train: int, seed: int,
          max_evaluations: int | None, command: str, say: Progress) -> tuple[RampDesign, VerificationReport]:
    """Design the leak-balancing ramp on ``n_train`` rigs drawn with ``seed``; verify it nominally."""
    from fcopt.design.ramp import MAX_EVALUATIONS

    w = nominal.simulation.window
    if not w.duration_s > 0:
        raise InfeasibleError(f"{problem.name}: the nominal optimum keeps no window; no ramp to design on it")
    times = training_times(problem, engine, n_train, seed, command, "ramp_training")

    def evaluate(profile):
        return times(SimulateTask(schedule=profile, series_step_s=0.0))

    floor = (problem.robust.target_nominal_share + RAMP_FLOOR_MARGIN) * nominal.measuring_time_s
    say("ramp", {"message": f"leak-balancing ramp on {n_train} training rigs (seed {seed})"})
    design = design_ramp(nominal.profile_position, (w.start_position_m, w.end_position_m), evaluate,
                         nominal_floor_s=floor, max_evaluations=max_evaluations or MAX_EVALUATIONS, progress=say)
    report, _, _ = verify_profile(problem, design.profile_position,
                                  predicted_measuring_time_s=design.nominal_measuring_time_s)
    return design, report


def distribution_rows(report: RobustReport) -> list[dict]:
    """One row per Monte Carlo schedule (the report's table)."""
    return [d.to_dict() for d in report.montecarlo.distributions]


__all__ = ["FRONTIER_LEVELS", "FrontierPoint", "LABELS", "LOOP_TRAINING_DRAWS", "RAMP_TRAINING_DRAWS", "RampCheck", "RobustReport", "Targets", "distribution_rows", "solve_levels",
           "robust_report", "targets", "training_times"]


