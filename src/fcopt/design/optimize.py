"""`fcopt optimize`: the verified voltage profile that maximises the measuring time.

Steps: baselines (nominal and best constant voltage), the kinematic bound, the optimum (by
collocation or by the shooting search), verification by forward simulation, and the
profiles by time and by piston position. Every optimum is verified before it is reported;
a result that fails verification says so (``verified = False``) and the CLI exits with 3.

With ``objective = "uncertainty"`` (collocation only) the optimum minimises the calibration's
u(f) instead, and the verified profile is also calibrated as ``fcopt calibrate`` does it
(replayed by piston position): its ``calibration`` is the u(f) that counts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable


from fcopt.design.baselines import (BestConstantVoltage, KinematicBound, best_constant_voltage, kinematic_bound,
                                    reported_on)
from fcopt.design.runs import RigSimulations
from fcopt.design.shooting import SHOOTING_BUDGET, ShootingResult, shooting_search
from fcopt.design.verification import VerificationReport, verify_profile
from fcopt.errors import OptionError
from fcopt.problem import Problem
from fcopt.results import csv_header, provenance, write_csv, write_json
from fcopt.simulate import CSV_COLUMNS, ConstantVoltage, SimulationResult, VoltageProfile, write_voltage_profile

METHODS = ("collocation", "shooting")

Progress = Callable[[str, dict], None]


@dataclass(frozen=True)
class DesignResult:
    """A verified (or failed) optimum with everything it is compared against.

    Attributes
    ----------
    problem, method : what was solved and how.
    measuring_time_s : the verified (simulated) measuring time of the optimum.
    verified : the verification verdict; ``verification`` has the details.
    profile_time, profile_position : the optimal profile by time and by piston position.
    simulation : the simulation of the optimum on the problem grid.
    baseline : the nominal constant-voltage run.
    best_constant : the best constant voltage.
    bound : the kinematic bound.
    solver : method-specific statistics (collocation: status, iterations, build and solve
        times, NLP size, mesh, max |dp| between nodes; shooting: simulations, wall time).
    shooting : the shape search, when it ran.
    wall_time_s : the whole command.
    session : the :class:`~fcopt.design.session.CollocationSession` that found the optimum
        (collocation; its NLP and solution, for parametric studies), else None.
    objective : "time" or "uncertainty".
    calibration : for the objective "uncertainty", the calibration of the verified profile by
        position (``fcopt calibrate``'s u(f), bias, budget's largest contributions).
    """

    problem: Problem
    method: str
    measuring_time_s: float
    verified: bool
    verification: VerificationReport
    profile_time: VoltageProfile
    profile_position: VoltageProfile
    simulation: SimulationResult
    baseline: SimulationResult
    best_constant: BestConstantVoltage
    bound: KinematicBound
    solver: dict
    shooting: ShootingResult | None
    wall_time_s: float
    session: Any = None
    objective: str = "time"
    calibration: dict | None = None

    def summary(self) -> dict:
        """JSON-safe summary with provenance (``summary.json``)."""
        b = self.bound
        best = self.best_constant
        gain_best = self.measuring_time_s / best.measuring_time_s if best.measuring_time_s > 0 else float("nan")
        w = self.simulation.window
        return {
            "command": "optimize",
            "problem": self.problem.name,
            "method": self.method,
            "objective": self.objective,
            "measuring_time_s": self.measuring_time_s,
            "verified": self.verified,
            "verification_message": self.verification.message,
            "baseline_voltage_v": self.problem.baseline.voltage_v,
            "baseline_measuring_time_s": self.baseline.measuring_time_s,
            "best_constant_voltage_v": best.voltage_v,
            "best_constant_measuring_time_s": best.measuring_time_s,
            "best_constant_search": {"range_v": list(best.search_range_v), "edge": best.search_edge,
                                     "simulations": len(best.evaluations),
                                     "maxima": [{"voltage_v": c.voltage_v, "measuring_time_s": c.measuring_time_s}
                                                for c in best.candidates]},
            "kinematic_bound_s": b.bound_s,
            "kinematic_bound_with_leak_s": b.bound_with_leak_s,
            "fraction_of_kinematic_bound": self.measuring_time_s / b.bound_s if b.bound_s > 0 else None,
            "gain_vs_best_constant": gain_best,
            "gain_vs_baseline": (self.measuring_time_s / self.baseline.measuring_time_s
                                 if self.baseline.measuring_time_s > 0 else None),
            "max_abs_dp_window_pa": w.max_abs_dp_pa,
            "window": w.to_dict(),
            **w.validity(),
            "verification": {
                "tolerance": self.verification.tolerance,
                "spread": self.verification.spread,
                "predicted_measuring_time_s": self.verification.predicted_measuring_time_s,
                "grid_dp_difference_window_pa": self.verification.grid_dp_difference_window_pa,
                "runs": [r.__dict__ for r in self.verification.runs],
            },
            "kinematic_bound": b.__dict__,
            "solver": self.solver,
            "shooting": None if self.shooting is None else {
                "measuring_time_s": self.shooting.measuring_time_s, "profile": self.shooting.profile.describe(),
                "parameters": dict(zip(("u_peak_v", "peak_start_s", "peak_end_s", "u_return_v", "ramp_v_per_s"),
                                       self.shooting.profile.values().tolist(), strict=True)),
                "n_simulations": self.shooting.n_simulations, "wall_time_s": self.shooting.wall_time_s},
            **({"calibration": self.calibration} if self.calibration is not None else {}),
            "provenance": provenance(self.problem, solver=self.solver.get("settings", {}),
                                     discretisation=self.solver.get("discretisation", {}),
                                     wall_time_s=self.wall_time_s),
        }

    def write(self, out_dir: Path, run: str = "") -> None:
        """Profiles, trajectory and summary into ``out_dir`` (which exists).

        Every CSV starts with ``#`` lines saying what produced it; ``run`` names the run (its
        result folder) there.
        """
        out_dir = Path(out_dir)
        verdict = "verified" if self.verified else "NOT VERIFIED"
        result = (f"measuring time: {self.measuring_time_s:.4f} s ({verdict} by simulation, "
                  f"|dp| <= {self.problem.limits.dp_max_pa:g} Pa), method {self.method}")
        header = lambda *lines: csv_header(self.problem, "optimize", run=run, lines=lines)  # noqa: E731
        write_voltage_profile(out_dir / "profile_time.csv", self.profile_time,
                              comments=header("the optimal control voltage by time since release", result))
        write_voltage_profile(out_dir / "profile_position.csv", self.profile_position,
                              comments=header("the optimal control voltage by piston position: the inverter's input",
                                              result))
        events = ("at a valve event the time repeats: the state just before the switch (old valve_target), then just "
                  "after it (new valve_target)")
        write_csv(out_dir / "trajectory.csv", {n: self.simulation.trajectory.outputs[n] for n in CSV_COLUMNS},
                  comments=header("simulation of the optimal profile by time on the problem grid", result, events))
        write_csv(out_dir / "baseline.csv", {n: self.baseline.trajectory.outputs[n] for n in CSV_COLUMNS},
                  comments=header(f"simulation of the baseline, constant {self.problem.baseline.voltage_v:g} V",
                                  f"measuring time: {self.baseline.measuring_time_s:.4f} s", events))
        write_json(out_dir / "summary.json", self.summary())


def optimize_problem(problem: Problem, *, method: str = "collocation", progress: Progress | None = None,
                     options: dict | None = None) -> DesignResult:
    """Find, verify and report the profile that maximises the measuring time.

    Parameters
    ----------
    problem : the validated problem.
    method : "collocation" (default) or "shooting".
    progress : callback(stage, info) for live display.
    options : method options (collocation: see :mod:`fcopt.design.collocation`; shooting:
        ``max_simulations``).
    """
    if method not in METHODS:
        raise OptionError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    from fcopt.design.collocation import CollocationSettings, check_options

    options = dict(options or {})
    if method == "shooting":
        if options.pop("objective", "time") != "time":
            raise OptionError("--objective uncertainty: needs --method collocation (the shape search maximises the "
                              "measuring time)")
        budget = int(options.pop("max_simulations", SHOOTING_BUDGET))
        _refuse_unknown(options, "shooting")
        settings = CollocationSettings()
    else:
        settings = check_options(options)
    t0 = time.perf_counter()
    say = progress or (lambda stage, info: None)
    runs = RigSimulations(problem)
    say("baseline", {})
    baseline = runs.run(ConstantVoltage(problem.baseline.voltage_v))
    say("best-constant", {})
    # search on the coarse grid of the collocation model (the measuring time agrees with the
    # problem's grid to ~1e-3, docs/verification.md), then report the best voltage simulated
    # on the problem's grid
    coarse = RigSimulations(problem, cells_per_volume=settings.cells_per_volume, cells_pipe=settings.cells_pipe)
    best = reported_on(best_constant_voltage(coarse), runs)
    bound = kinematic_bound(runs)
    shooting = session = None

    def verify(profile, predicted=float("nan"), between_nodes=float("nan")):
        say("verify", {})
        return verify_profile(problem, profile, runs=runs, predicted_measuring_time_s=predicted,
                              between_nodes_dp_pa=between_nodes)

    if method == "shooting":
        shooting = shooting_search(runs, max_simulations=budget,
                                   progress=lambda n, t: say("shooting", {"simulations": n, "best_s": t,
                                                                          "budget": budget}))
        profile_time = shooting.profile.to_profile(problem.simulation.duration_s)
        solver = {"method": "shooting", "n_simulations": shooting.n_simulations,
                  "wall_time_s": shooting.wall_time_s, "search": "bounded Nelder-Mead with restarts",
                  "settings": {"max_simulations": budget}, "discretisation": {
                      "cells_per_volume": problem.grid.cells_per_volume, "cells_pipe": problem.grid.cells_pipe}}
        report, sim, prof_pos = verify(profile_time)
    else:
        from fcopt.design.session import CollocationSession

        session = CollocationSession(problem, best_voltage_v=best.voltage_v, progress=say, coarse_runs=coarse,
                                     **options)
        colloc = session.first()
        report, sim, prof_pos = verify(colloc.profile_time, colloc.predicted_measuring_time_s,
                                       colloc.max_abs_dp_between_nodes_pa)
        # refine and re-solve while simulation and collocation disagree
        while not report.verified and session.can_refine():
            colloc = session.refine(report.message)
            report, sim, prof_pos = verify(colloc.profile_time, colloc.predicted_measuring_time_s,
                                           colloc.max_abs_dp_between_nodes_pa)
        profile_time = colloc.profile_time
        solver = colloc.stats
    calibration = None
    if settings.objective == "uncertainty" and report.verified:
        say("calibrate", {})
        calibration = calibrate_profile(problem, prof_pos, f"optimum for u(f) by position, verified "
                                                           f"{report.measuring_time_s:.3f} s")
    return DesignResult(problem=problem, method=method, measuring_time_s=report.measuring_time_s,
                          verified=report.verified, verification=report, profile_time=profile_time,
                          profile_position=prof_pos, simulation=sim, baseline=baseline, best_constant=best,
                          bound=bound, solver=solver, shooting=shooting, wall_time_s=time.perf_counter() - t0,
                          session=session, objective=settings.objective, calibration=calibration)


def calibrate_profile(problem: Problem, profile: VoltageProfile, note: str, seed: int = 0) -> dict:
    """``fcopt calibrate`` of a profile (default instruments and corrections): the figures it reports."""
    from fcopt.calibration.profiles import Profile, calibrate_problem

    res, _ = calibrate_problem(problem, Profile("optimal-uncertainty", profile, note), seed=seed)
    return {"u_f": res.u_f, "U_f_95": res.U_f_95, "uncertainty_method": res.comparison.use, "gum_u_f": res.gum.u_f,
            "monte_carlo_u_f": res.monte_carlo.u_f, "u_random": res.gum.u_random, "f": res.f, "f_true": res.f_true,
            "bias": res.bias, "measuring_time_s": res.measuring_time_s,
            "pulses": res.evaluation.readings.pulse_intervals,
            "largest_contributions": [{"quantity": r.quantity, "contribution": r.contribution}
                                      for r in res.gum.largest(5)],
            "seed": seed, "corrections": res.corrections.describe()}


def _refuse_unknown(options: dict[str, Any], method: str) -> None:
    if options:
        raise OptionError(f"optimize --method {method}: unknown option(s) {', '.join(sorted(options))}")
