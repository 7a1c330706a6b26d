"""Calibrations of a problem under one or several voltage profiles.

Profiles are named as on the command line: ``baseline`` (the problem's constant voltage),
``best-constant`` (the constant voltage with the longest measuring time, searched as
``fcopt optimize`` does), ``optimal`` (the verified optimum of
:func:`fcopt.design.optimize.optimize_problem`, replayed by piston position: the inverter
follows the position), ``optimal-uncertainty`` (the verified optimum of ``fcopt optimize
--objective uncertainty``, which minimises u(f)), or the path of a voltage-profile CSV.

Every profile is simulated with tighter integrator tolerances than the problem's (at most
``rtol = 1e-8``, ``atol = 1e-7``): the calibration compares the meter's volume with the
prover's to parts in 10^6, and the record's own mass balance must close below that
(:attr:`fcopt.calibration.run.Truth.mass_balance_residual` reports it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

from fcopt.calibration.instruments import Instruments
from fcopt.calibration.meter import TurbineMeter
from fcopt.calibration.record import CalibrationRecord
from fcopt.calibration.reduction import Corrections
from fcopt.calibration.run import CalibrationResult, calibrate_record
from fcopt.errors import FcoptError, InputError, VerificationError
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, SimulationOptions, SimulationResult, read_voltage_profile, simulate_problem

NAMED_PROFILES = ("baseline", "best-constant", "optimal", "optimal-uncertainty")

#: Integrator tolerances of a calibration run (upper bounds on the problem's).
CALIBRATION_RTOL = 1e-8
CALIBRATION_ATOL = 1e-7

Progress = Callable[[str], None]


def calibration_options(problem: Problem) -> SimulationOptions:
    """Simulation settings of a calibration run (see the module docstring)."""
    sim = problem.simulation
    return SimulationOptions.from_problem(problem, rtol=min(sim.rtol, CALIBRATION_RTOL),
                                          atol=min(sim.atol, CALIBRATION_ATOL))


@dataclass(frozen=True)
class Profile:
    """A voltage schedule to calibrate with, and what it is."""

    name: str
    schedule: object
    note: str


class ProfileSource:
    """Resolves profile names for one problem; the optimum is computed once and shared."""

    def __init__(self, problem: Problem, progress: Progress | None = None, optimize_options: dict | None = None):
        self.problem = problem
        self.say = progress or (lambda message: None)
        self.optimize_options = optimize_options
        self._optimum = None
        self._optimum_u = None
        self._best = None

    def sharing(self, problem: Problem) -> "ProfileSource":
        """A source for ``problem`` that shares this one's optimum and best constant voltage.

        Only for a problem that differs in what the profiles do not depend on: the
        instruments and the meter (``[instruments]``, ``[turbine]``).
        """
        mine, theirs = self.problem.to_dict(), problem.to_dict()
        changed = sorted(k for k in mine if mine[k] != theirs[k] and k not in ("instruments", "turbine", "meta"))
        if changed:
            raise InputError(f"ProfileSource.sharing: the problems differ in [{'], ['.join(changed)}], which the "
                             f"profiles depend on")
        other = ProfileSource(problem, self.say, self.optimize_options)
        other._optimum, other._optimum_u, other._best = self._optimum, self._optimum_u, self._best
        return other

    def optimum(self):
        """The verified optimum (``fcopt optimize``), computed on first use."""
        if self._optimum is None:
            from fcopt.design.optimize import optimize_problem

            self.say("optimising the profile (fcopt optimize)")
            self._optimum = optimize_problem(self.problem, options=self.optimize_options,
                                             progress=lambda stage, info: self.say(f"optimize: {stage}")
                                             if stage != "ipopt" else None)
        return self._optimum

    @property
    def computed_optimum_uncertainty(self):
        """The optimum for u(f) if it was computed (and succeeded), else None."""
        return self._optimum_u

    def optimum_uncertainty(self):
        """The verified optimum for u(f) (``fcopt optimize --objective uncertainty``), computed on first use."""
        if self._optimum_u is None:
            from fcopt.design.optimize import optimize_problem

            self.say("optimising the profile for u(f) (fcopt optimize --objective uncertainty)")
            options = {**(self.optimize_options or {}), "objective": "uncertainty"}
            self._optimum_u = optimize_problem(self.problem, options=options,
                                               progress=lambda stage, info: self.say(f"optimize: {stage}")
                                               if stage != "ipopt" else None)
        return self._optimum_u

    def best_constant_voltage(self) -> float:
        """The best constant voltage: from the optimum if it was computed, else by the same search."""
        if self._best is None:
            if self._optimum is not None:
                self._best = self._optimum.best_constant.voltage_v
            else:
                from fcopt.design.baselines import best_constant_voltage
                from fcopt.design.runs import RigSimulations

                self.say("searching the best constant voltage")
                # the coarse grid of the optimiser's search (its measuring time agrees with the
                # problem grid's to ~1e-4)
                self._best = best_constant_voltage(RigSimulations(self.problem, cells_per_volume=2, cells_pipe=2)).voltage_v
        return self._best

    def resolve(self, name: str) -> Profile:
        """The profile called ``name`` (a named profile or a CSV path)."""
        prob = self.problem
        inv = prob.inverter
        if name == "baseline":
            u = prob.baseline.voltage_v
            return Profile(name, ConstantVoltage(u), f"constant {u:g} V ([baseline] voltage_v)")
        if name == "best-constant":
            u = self.best_constant_voltage()
            return Profile(name, ConstantVoltage(u), f"constant {u:.3f} V (longest constant-voltage window)")
        if name == "optimal":
            opt = self.optimum()
            if not opt.verified:
                raise VerificationError(f"optimal profile not verified: {opt.verification.message}")
            return Profile(name, opt.profile_position, f"optimum by position, verified {opt.measuring_time_s:.3f} s")
        if name == "optimal-uncertainty":
            opt = self.optimum_uncertainty()
            if not opt.verified:
                raise VerificationError(f"u(f)-optimal profile not verified: {opt.verification.message}")
            return Profile(name, opt.profile_position, f"optimum for u(f) by position, verified "
                                                       f"{opt.measuring_time_s:.3f} s")
        path = Path(name)
        if path.suffix.lower() != ".csv" and not path.exists():
            raise InputError(f"--compare {name!r}: expected baseline, best-constant, optimal, optimal-uncertainty or a "
                             f"voltage-profile CSV")
        return Profile(path.name, read_voltage_profile(path, min_voltage_v=inv.min_voltage_v,
                                                       max_voltage_v=inv.max_voltage_v), f"from {path}")


def simulate_for_calibration(problem: Problem, schedule) -> SimulationResult:
    """Simulate a schedule with the calibration's integrator settings."""
    return simulate_problem(problem, schedule, options=calibration_options(problem))


def calibrate_problem(problem: Problem, profile: Profile, *, instruments: Instruments | None = None,
                      corrections: Corrections | None = None, seed: int = 0, repeat: int = 0,
                      mc_max_draws: int = 200000, progress: Progress | None = None
                      ) -> tuple[CalibrationResult, SimulationResult]:
    """Simulate ``profile`` on ``problem`` and calibrate the problem's meter on the record."""
    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    say(f"simulating {profile.name}")
    sim = simulate_for_calibration(problem, profile.schedule)
    record = CalibrationRecord.from_simulation(sim)
    result = calibrate_record(record, TurbineMeter.from_problem(problem),
                              instruments or Instruments.from_problem(problem), corrections, seed=seed, repeat=repeat,
                              mc_max_draws=mc_max_draws, problem=problem, label=profile.name,
                              measuring_time_s=sim.measuring_time_s, progress=progress)
    extra = {"profile_note": profile.note, "schedule": profile.schedule.describe(),
             "simulation": {"rtol": sim.options.rtol, "atol_scaled": sim.options.atol,
                            "cells_per_volume": sim.cells_per_volume, "cells_pipe": sim.cells_pipe,
                            "stop_reason": sim.trajectory.stop_reason, "window_end_reason": sim.window.end_reason}}
    return replace(result, extra=extra, wall_time_s=time.perf_counter() - t0), sim


@dataclass(frozen=True)
class ComparisonRow:
    """One profile of a comparison: its calibration, or why there is none."""

    name: str
    result: CalibrationResult | None
    simulation: SimulationResult | None
    error: FcoptError | None = None


def compare_profiles(problem: Problem, names: Sequence[str], *, instruments: Instruments | None = None,
                     corrections: Corrections | None = None, seed: int = 0, mc_max_draws: int = 200000,
                     progress: Progress | None = None, optimize_options: dict | None = None,
                     source: ProfileSource | None = None) -> list[ComparisonRow]:
    """Calibrate ``problem`` under each named profile with the same instruments and seed.

    A profile that cannot be made (an unverified optimum, a solver failure) is kept as a row
    with its error, so the others are still compared. ``source`` reuses the profiles of an
    earlier comparison of the same problem (the optimum is computed once).
    """
    if not names:
        raise InputError("--compare: expected a comma-separated list, e.g. baseline,best-constant,optimal")
    source = source or ProfileSource(problem, progress, optimize_options)
    # read every CSV before any long computation, so a bad file fails at once (exit code 2)
    ready = {i: source.resolve(n) for i, n in enumerate(names)
             if n not in ("best-constant", "optimal", "optimal-uncertainty")}
    # the optimum carries the best constant voltage: compute it first when both are asked for
    order = sorted(range(len(names)), key=lambda i: 0 if names[i] == "optimal" else 1)
    done: dict[int, ComparisonRow] = {}
    for i in order:
        name = names[i]
        try:
            profile = ready[i] if i in ready else source.resolve(name)
            result, sim = calibrate_problem(problem, profile, instruments=instruments, corrections=corrections,
                                            seed=seed, mc_max_draws=mc_max_draws, progress=progress)
            done[i] = ComparisonRow(profile.name, result, sim)
        except InputError:
            raise
        except FcoptError as exc:
            done[i] = ComparisonRow(name, None, None, exc)
    return [done[i] for i in range(len(names))]


def comparison_markdown(prob: Problem, rows: Sequence[ComparisonRow]) -> str:
    """The comparison as Markdown (``comparison.md``, the measured tables of docs/calibrate.md).

    Two tables: the calibration of each profile (figures in 1e-6), and its bias split into the
    parts of :attr:`fcopt.calibration.CalibrationResult.bias_parts` (exact instruments).
    """
    lines = [f"**{prob.name}** ({prob.flow.flow_m3_per_h:g} m³/h, {prob.gas.medium}, "
             f"{prob.gas.inlet_pressure_pa / 1e5:.3g} bar; f, bias and u in 1e-6)", "",
             "| profile | window | pulses | f | f_true | bias | u(f) | of which random | bias / u | "
             "largest contributions |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    parts = ["| profile | window opens | rotor dynamics | pulse timing | prover side | of which check valve |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for row in rows:
        res = row.result
        if res is None:
            lines.append(f"| {row.name} | not available: {row.error} | | | | | | | | |")
            continue
        top = ", ".join(f"{r.quantity} {r.contribution * 1e6:.0f}" for r in res.gum.largest(3))
        lines.append(f"| {row.name} | {res.measuring_time_s:.3f} s | {res.evaluation.readings.pulse_intervals} | "
                     f"{res.f * 1e6:+.0f} | {res.f_true * 1e6:+.0f} | {res.bias * 1e6:+.0f} | "
                     f"{res.u_f * 1e6:.0f} | {res.gum.u_random * 1e6:.0f} | {res.bias / res.u_f:+.2f} | {top} |")
        b = res.bias_parts
        valve = b.get("prover_reduction_parts", {}).get("check_valve", float("nan"))
        parts.append(f"| {row.name} | {res.evaluation.readings.triggers.start_s:.2f} s | "
                     f"{b['meter_dynamics'] * 1e6:+.0f} | {b['pulse_timing'] * 1e6:+.0f} | "
                     f"{b['prover_reduction'] * 1e6:+.0f} | {valve * 1e6:+.0f} |")
    return "\n".join(lines + ["", "Bias of the procedure (exact instruments, 1e-6):", ""] + parts) + "\n"
