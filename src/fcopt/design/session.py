"""Solving the measuring-time problem: initial guesses from simulations, the first solve, the
relaxed start for an infeasible guess, refinement after a failed verification
(:class:`CollocationSession`); the problem itself is :class:`fcopt.design.collocation.MeasuringTimeOCP`."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any, Callable

import numpy as np

from fcopt import ocp
from fcopt.design.baselines import best_constant_voltage, usable_voltage_range
from fcopt.design.runs import RigSimulations
from fcopt.design.shapes import PeakReturnRamp
from fcopt.errors import InfeasibleError
from fcopt.plant import steady_initial_state
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, SimulationOptions
from fcopt.design.collocation import (ACCEPT_VIOLATION, check_options, CollocationResult, CollocationSettings,
                                       MeasuringTimeOCP)


def augmented_guess(runs: RigSimulations, result, durations) -> ocp.Guess:
    """A collocation guess from a simulation: its states, the two integrals, its voltage."""
    tr = result.trajectory
    ts, xs, us = tr.t_s, tr.x, tr["u_v"]
    v_n = runs.problem.flow.flow_m3_per_h / 3600.0
    q_rel = tr["meter_flow_m3_per_h"] / 3600.0 / v_n
    leak_rel = tr["leak_m3_per_s"] / v_n
    z_q = np.r_[0.0, np.cumsum(0.5 * (q_rel[1:] + q_rel[:-1]) * np.diff(ts))]
    z_l = np.r_[0.0, np.cumsum(0.5 * (leak_rel[1:] + leak_rel[:-1]) * np.diff(ts))]
    rows = np.vstack([xs, z_q, z_l])

    def trajectory(t):
        return np.array([np.interp(t, ts, r) for r in rows]), [float(np.interp(t, ts, us))]

    params = {}
    w = result.window
    if runs.problem.limits.meter_flow_tolerance < 1.0 and w.duration_s > 0:
        params["meter_mean"] = float(w.mean_meter_flow_m3_per_h / runs.problem.flow.flow_m3_per_h)
    return ocp.Guess(trajectory=trajectory, durations=list(durations), parameters=params or None)


def valve_switch_times(result) -> np.ndarray:
    """Times (s) at which a simulated run's check valve switches (closes or reopens)."""
    tr = result.trajectory
    return tr.t_s[np.nonzero(np.diff(tr["valve_target"]) != 0)[0]]


def start_up_reopenings(result) -> int | None:
    """How often the check valve reopens before a simulated run's valid window (None: no window
    after a closing of the valve)."""
    w = result.window
    before = valve_switch_times(result)
    before = before[before < w.start_s] if w.duration_s > 0 else before[:0]
    if before.size % 2 == 0:      # no closing, or the valve open at the window's start
        return None
    return (before.size - 1) // 2


def start_from_result(runs: RigSimulations, result, reopenings: int = 0) -> tuple[Any, float] | None:
    """A collocation guess (and its window) from a simulated run, for the phases of
    :class:`MeasuringTimeOCP` with ``reopenings`` (None if the run's valve does not switch so).

    With 0 the accelerate phase runs from the valve's first closing to the window, whatever the
    valve does between; with ``reopenings`` > 0 the run must reopen it exactly that often."""
    w = result.window
    times = valve_switch_times(result)
    if times.size == 0 or w.duration_s <= 0:
        return None
    if reopenings == 0:
        t_close = float(times[0])
        if w.start_s <= t_close:
            return None
        durations = [t_close, max(w.start_s - t_close, 2e-3), w.duration_s]
    else:
        before = times[times < w.start_s]
        if before.size != 2 * reopenings + 1:
            return None
        durations = [*np.maximum(np.diff(np.r_[0.0, before]), 2e-3), max(w.start_s - before[-1], 2e-3),
                     w.duration_s]
    return augmented_guess(runs, result, durations), w.duration_s


def guess_from_schedule(runs: RigSimulations, schedule, reopenings: int = 0) -> tuple[Any, float] | None:
    """A collocation guess from a simulated schedule whose valid window follows the valve's closing
    (see :func:`start_from_result`)."""
    return start_from_result(runs, runs.run(schedule), reopenings)


def choose_start(runs: RigSimulations, schedules) -> tuple[Any, float, Any, int] | None:
    """The best start among simulated schedules: (guess, window s, schedule, reopenings).

    The longest window wins. Where one schedule's start-up keeps the valve closed after its
    first closing, the phases are the usual three (any schedule's run can start them); only
    where every start-up with a window reopens the valve do the phases follow the best one's
    reopenings (:class:`MeasuringTimeOCP` ``reopenings``): the three phases then admit no
    start from a simulation.
    """
    runs_ = [(sched, runs.run(sched)) for sched in schedules]
    plain = [(start_from_result(runs, res), sched, start_up_reopenings(res)) for sched, res in runs_]
    plain = [(g[1], g[0], sched, k) for g, sched, k in plain if g is not None]
    if not plain:
        return None
    if any(not k for *_, k in plain):   # 0, or a run that defies the count: the usual phases
        t, g, sched, _ = max(plain, key=lambda c: c[0])
        return g, t, sched, 0
    reopening = []
    for sched, res in runs_:
        k = start_up_reopenings(res)
        g = start_from_result(runs, res, k) if k else None
        if g is not None:
            reopening.append((g[1], g[0], sched, k))
    if not reopening:
        return None
    t, g, sched, k = max(reopening, key=lambda c: c[0])
    return g, t, sched, k


#: Peak-return-ramp start-ups tried as guesses around the best constant voltage: (peak above it,
#: drop below it) in V. The paper's hand-tuned profile peaks 0.85 V above its final level; the
#: three shapes bracket that by about a factor of two.
_CANDIDATE_SHAPES_V = ((0.8, 0.2), (0.5, 0.1), (1.2, 0.3))
#: Times (s) of the candidate peaks: from just after the inverter's ramp to the piston reaching
#: the gas velocity at constant voltage.
_CANDIDATE_PEAK_S = (0.45, 0.55)
#: Slope (V/s) of the candidates' final ramp, against the cable drag that grows along the stroke.
_CANDIDATE_RAMP_V_PER_S = 0.04


def candidate_guesses(runs: RigSimulations, u_best_v: float):
    """Schedules to start from: the best constant voltage and peak-return-ramp shapes near it."""
    lo, hi = usable_voltage_range(runs.problem)
    slew = runs.problem.inverter.slew_rate_v_per_s
    clip = lambda u: float(min(max(u, lo), hi))  # noqa: E731
    yield ConstantVoltage(u_best_v)
    for peak, drop in _CANDIDATE_SHAPES_V:
        yield PeakReturnRamp(clip(u_best_v + peak), *_CANDIDATE_PEAK_S, clip(u_best_v - drop),
                             _CANDIDATE_RAMP_V_PER_S, slew)


def reopening_note(reopenings: int) -> str:
    """`` (the valve reopens n times during the start-up)`` for n > 0, else ""."""
    if not reopenings:
        return ""
    return f" (the valve reopens {reopenings} time{'s' if reopenings > 1 else ''} during the start-up)"


class CollocationSession:
    """Solve, then refine on request: the optimiser side of optimize's verify-refine loop.

    Parameters
    ----------
    problem : the problem.
    best_voltage_v : best constant voltage (centre of the candidate guesses).
    progress : callback(stage, info).
    coarse_runs : simulations on the optimisation grid to reuse.
    options : see :class:`CollocationSettings`.
    """

    def __init__(self, problem: Problem, *, best_voltage_v: float | None = None,
                 progress: Callable[[str, dict], None] | None = None, coarse_runs: RigSimulations | None = None,
                 **options):
        self.settings = check_options(options)
        self._coarse_runs = coarse_runs
        self.problem = problem
        self.say = progress or (lambda stage, info: None)
        self.best_voltage_v = best_voltage_v
        self.history: list[dict] = []
        self.refinements = 0
        self.t_start = time.perf_counter()
        self.build_time_s = 0.0
        self.solve_time_s = 0.0
        self.iterations = 0
        self.accepted: list[dict] = []

    def _hook(self, info):
        self.say("ipopt", {"iter": info.iteration, "objective": info.objective, "inf_pr": info.inf_pr,
                           "inf_du": info.inf_du, "mu": info.mu})

    def _build(self, settings: CollocationSettings, meshes=None, relaxed_duration_s=None,
               reopenings: int = 0) -> MeasuringTimeOCP:
        self.say("collocation", {"message": "building the NLP" + (
            " (JIT: the first build of a structure compiles for ~2-3 min, then it is cached)"
            if settings.jit else "")})
        reuse = self._coarse_runs.plant if self._coarse_runs is not None else None
        mt = MeasuringTimeOCP(self.problem, settings, meshes, relaxed_duration_s=relaxed_duration_s, plant=reuse,
                              reopenings=reopenings)
        self.build_time_s += mt.build_time_s
        return mt

    def _solve(self, mt: MeasuringTimeOCP, guess):
        best: dict = {}
        hook = self._hook
        if mt.budget is not None:
            rows = mt.nlp.constraints

            def hook(info):
                # the u(f) problem: remember the best feasible iterate (see _pick)
                self._hook(info)
                if info.g is not None and info.objective < best.get("objective", np.inf):
                    violation = rows.max_violation(info.g)
                    if violation <= ACCEPT_VIOLATION:
                        best.update(objective=info.objective, info=info, violation=violation)

        sol = mt.solve(self.init_x, guess, callback=hook)
        if sol.stats.status == "User_Requested_Stop":   # only Ctrl-C stops IPOPT here
            raise KeyboardInterrupt
        self.solve_time_s += sol.stats.solve_time
        self.iterations += sol.stats.iterations
        self.best_iterate = mt.nlp.iterate_solution(best["info"], sol) if best else None
        self.best_iterate_number = best["info"].iteration if best else None
        return sol

    def first(self) -> CollocationResult:
        """Build, find a guess by simulation, solve (for u(f): from the time optimum)."""
        if self.settings.objective == "uncertainty":
            return self._first_uncertainty()
        prob, settings = self.problem, self.settings
        cr = self._coarse_runs
        if cr is not None and (cr.plant.config.cells_per_volume, cr.plant.config.cells_pipe) == (
                settings.cells_per_volume, settings.cells_pipe):
            self.opt_runs = cr
        else:
            self.opt_runs = RigSimulations(prob, cells_per_volume=settings.cells_per_volume,
                                    cells_pipe=settings.cells_pipe, options=SimulationOptions.from_problem(prob))
        best_u = (self.best_voltage_v if self.best_voltage_v is not None
                  else best_constant_voltage(self.opt_runs).voltage_v)
        chosen = choose_start(self.opt_runs, candidate_guesses(self.opt_runs, best_u))
        self.mt = self._build(settings, reopenings=chosen[3] if chosen is not None else 0)
        init = steady_initial_state(self.mt.plant, self.mt.p, s0_m=prob.cylinder.start_position_m)
        self.init_x = init.x
        if chosen is not None:
            guess, guess_time, guess_sched, _ = chosen
            described = guess_sched.describe() + reopening_note(self.mt.reopenings)
        else:
            # no simulated schedule has a valid window: find a feasible start with the relaxed
            # problem (band half-width minimised over a short measuring phase); if even that
            # needs more than the band, the request is infeasible
            why = (f"no start-up gives a valid window in simulation (best constant voltage {best_u:.3f} V and "
                   "peak-return-ramp shapes near it)")
            relaxed, message = self.relaxed(why, best_u)
            if relaxed is None:
                raise InfeasibleError(message)
            guess, guess_time = relaxed, float(relaxed.durations[-1])
            described = f"relaxed problem (band half-width {relaxed.parameters['band_pa']:.2f} Pa)"
        self.guess_info = {"guess": described, "guess_measuring_time_s": guess_time}
        self.say("collocation", {"message": f"solving (guess: {described}, {guess_time:.3f} s)"})
        self.sol = self._solve(self.mt, guess)
        if not self.sol.stats.success:
            why = (f"IPOPT did not converge from {described} ({self.sol.stats.status}); most violated: "
                   f"{'; '.join(str(r) for r in self.sol.violations(3))}")
            if self.mt.reopenings:
                # the relaxed problem's start-up (and so its solution) has the three phases
                self.mt = self._build(settings)
            relaxed, message = self.relaxed(why, best_u)
            if relaxed is None:
                raise InfeasibleError(message)
            # the relaxed problem found a start inside the band: solve again from it
            self.guess_info = {"guess": f"relaxed problem (band half-width {relaxed.parameters['band_pa']:.2f} Pa) "
                                        f"after: {why}", "guess_measuring_time_s": float(relaxed.durations[-1])}
            self.sol = self._solve(self.mt, relaxed)
            if not self.sol.stats.success:
                raise InfeasibleError(f"{prob.name}: {why}; and again from the relaxed problem's start "
                                      f"({self.sol.stats.status})")
        return self._result()

    def _first_uncertainty(self) -> CollocationResult:
        """Solve the time problem, then minimise u(f) from its optimum (same constraints).

        Starting from the time optimum, IPOPT's result can only lower u(f) on the collocation
        model (it is a descent from a feasible point), so the time optimum is the figure to beat.
        """
        from fcopt.design.uncertainty_objective import U_REF

        time_session = CollocationSession(self.problem, best_voltage_v=self.best_voltage_v, progress=self.say,
                                          coarse_runs=self._coarse_runs,
                                          **{**self.settings.to_dict(), "objective": "time"})
        time_result = time_session.first()
        self.opt_runs, self.init_x = time_session.opt_runs, time_session.init_x
        self.build_time_s += time_session.build_time_s
        self.solve_time_s += time_session.solve_time_s
        self.iterations += time_session.iterations
        self.mt = self._build(self.settings)
        start = self.mt.with_budget_states(time_session.sol)
        fig = self.mt.solution_figures(start)
        self.time_stage = {"predicted_measuring_time_s": time_result.predicted_measuring_time_s,
                           "predicted_u_f": self.mt.budget.u_f(fig), "iterations": time_session.iterations,
                           "guess": time_session.guess_info.get("guess", "")}
        self.guess_info = {"guess": "the time optimum (collocation)",
                           "guess_measuring_time_s": time_result.predicted_measuring_time_s}
        self.say("collocation", {"message": f"minimising u(f) from the time optimum ({time_result.predicted_measuring_time_s:.3f} s, "
                                            f"u(f) {1e6 * self.time_stage['predicted_u_f']:.0f}e-6 predicted)"})
        self.start_objective = (self.time_stage["predicted_u_f"] / U_REF) ** 2
        raw = self._solve(self.mt, start)
        self.sol = self._pick(raw)
        if self.sol is None:
            raise InfeasibleError(f"{self.problem.name}: minimising u(f) from the time optimum did not converge "
                                  f"({raw.stats.status}) and no feasible iterate below the start's u(f) was met; "
                                  f"most violated: {'; '.join(str(r) for r in raw.violations(3))}")
        return self._result()

    def _pick(self, sol):
        """The solution to go on with: a converged one; for the u(f) problem also the best
        feasible iterate (scaled violation <= ``ACCEPT_VIOLATION``) below the start's objective,
        the last iterate or an earlier one; None when there is none."""
        if sol.stats.success:
            return sol
        if self.settings.objective != "uncertainty":
            return None
        candidates = [("last", sol, sol.max_violation, None)]
        if self.best_iterate is not None:
            candidates.append(("best feasible", self.best_iterate, self.best_iterate.max_violation,
                               self.best_iterate_number))
        chosen = None
        for which, cand, violation, number in candidates:
            usable = violation <= ACCEPT_VIOLATION and cand.objective < self.start_objective
            if usable and (chosen is None or cand.objective < chosen.objective):
                chosen = cand
            self.accepted.append({"solve": self.refinements, "status": sol.stats.status, "iterate": which,
                                  "iteration": number,
                                  "max_violation": violation, "objective": cand.objective, "usable": usable})
        return chosen

    def can_refine(self) -> bool:
        """True while refinements are left."""
        return self.refinements < self.settings.max_refinements

    def refine(self, reason: str) -> CollocationResult:
        """Split the intervals with the largest between-node errors, widen the margin by 1 Pa,
        and re-solve warm-started from the previous solution."""
        self.refinements += 1
        meshes = ocp.split_worst_intervals(self.mt.nlp, self.sol)    # the worst quarter halved
        settings = replace(self.mt.settings, margin_pa=self.mt.settings.margin_pa + 1.0)
        self.say("collocation", {"message": f"refining ({reason})"})
        previous = self.sol
        self.mt = self._build(settings, meshes, reopenings=self.mt.reopenings)
        raw = self._solve(self.mt, previous)
        self.sol = self._pick(raw)
        if self.sol is None:
            raise InfeasibleError(f"{self.problem.name}: re-solve after refinement failed ({raw.stats.status})")
        return self._result(reason)

    def _result(self, reason: str = "") -> CollocationResult:
        mt, sol = self.mt, self.sol
        dp_nodes = mt.dp_between_nodes(sol)
        self.history.append({
            "intervals": [ph.n_intervals for ph in mt.ocp.phases], "margin_pa": mt.settings.margin_pa,
            "status": sol.stats.status, "iterations": sol.stats.iterations,
            "predicted_measuring_time_s": float(sol.durations[-1]), "max_abs_dp_between_nodes_pa": dp_nodes,
            "reason": reason})
        stats = {
            "method": "collocation",
            "status": sol.stats.status,
            "iterations": self.iterations,
            "build_time_s": self.build_time_s,
            "solve_time_s": self.solve_time_s,
            "wall_time_s": time.perf_counter() - self.t_start,
            "n_variables": mt.nlp.n_variables,
            "n_constraints": mt.nlp.n_constraints,
            "refinements": self.refinements,
            "predicted_measuring_time_s": float(sol.durations[-1]),
            "valve_reopenings": mt.reopenings,
            "durations_s": [float(d) for d in sol.durations],
            "max_abs_dp_between_nodes_pa": dp_nodes,
            "dp_solve_limit_pa": mt.dp_solve_pa,
            "objective": mt.settings.objective,
            **self._budget_stats(mt, sol),
            **self.guess_info,
            "history": list(self.history),
            "settings": mt.settings.to_dict() | {"ipopt": mt.ipopt_options},
            "discretisation": {"optimisation_cells_per_volume": mt.settings.cells_per_volume,
                               "optimisation_cells_pipe": mt.settings.cells_pipe,
                               "intervals": [ph.n_intervals for ph in mt.ocp.phases],
                               "degree": mt.settings.degree, "scheme": mt.settings.scheme,
                               "derivatives": mt.nlp.derivatives,
                               "verification_cells_per_volume": self.problem.grid.cells_per_volume},
        }
        return CollocationResult(profile_time=mt.profile(sol), predicted_measuring_time_s=float(sol.durations[-1]),
                                 durations_s=tuple(float(d) for d in sol.durations),
                                 max_abs_dp_between_nodes_pa=dp_nodes, stats=stats)

    def _budget_stats(self, mt: MeasuringTimeOCP, sol) -> dict:
        """The collocation's own u(f) and its largest contributions (objective "uncertainty")."""
        if mt.budget is None:
            return {}
        fig = mt.solution_figures(sol)
        top = list(mt.budget.contributions(fig).items())[:5]
        return {"predicted_u_f": mt.budget.u_f(fig), "unconverged_iterates": list(self.accepted),
                "predicted_contributions": [{"quantity": n, "contribution": c} for n, c in top],
                "time_stage": getattr(self, "time_stage", None)}

    def relaxed(self, why: str, best_u: float):
        """The relaxed problem: the smallest achievable max |dp| over a short measurement.

        Solves the same three phases with a measuring phase of fixed length (0.5 s), the band
        half-width as the decision variable (minimised) and the valve closed (the other window
        conditions dropped). Returns (solution, message): the solution when the band fits within
        dp_max - margin (a feasible start for the real problem), else (None, a diagnosis with the
        smallest band and the active constraints).
        """
        prob = self.problem
        duration = 0.5
        u_hi = usable_voltage_range(prob)[1]
        full = self.opt_runs.run(ConstantVoltage(u_hi)).trajectory
        v_gas = float(full["gas_velocity_m_per_s"][0])
        v_peak = float(np.max(full["v_m_per_s"]))
        speed = (f"at the highest voltage of the motor law ({u_hi:g} V) the piston peaks at {v_peak:.3f} m/s "
                 f"against a gas velocity of {v_gas:.3f} m/s")
        why = f"{why}; {speed}"
        try:
            mt = self._build(self.settings, relaxed_duration_s=duration)
            res = self.opt_runs.run(ConstantVoltage(best_u))
            tr = res.trajectory
            switches = valve_switch_times(res)
            t_close = float(switches[0]) if switches.size else 0.3
            guess = augmented_guess(self.opt_runs, res, [t_close, 0.5, duration])
            guess = ocp.Guess(trajectory=guess.trajectory, durations=guess.durations,
                              parameters={"band_pa": float(np.max(np.abs(tr["dp_pa"])))})
            sol = self._solve(mt, guess)
        except Exception as exc:  # the diagnosis must not hide the original reason
            return None, f"{prob.name}: infeasible: {why}; the relaxed problem could not be solved either ({exc})"
        if not sol.stats.success:
            # IPOPT's infeasibility is local (one start): another start may solve the point (seen at
            # natural gas, 20 bar, 120 m3/h, solved from its neighbour), so this is no proof
            return None, (f"{prob.name}: infeasible: {why}. Even the relaxed problem ({duration:g} s of measurement with "
                          f"the band half-width free and the valve closed) was not solved from the best constant "
                          f"voltage's start-up ({sol.stats.status}, a local verdict): IPOPT found no profile that "
                          "keeps dp below open_dp, the check valve kept reopening")
        band = sol.parameters["band_pa"]
        if band <= self.mt.dp_solve_pa:
            return sol, ""
        u_all = np.concatenate([ph.controls[:, 0] for ph in sol.phases])
        at_max = float(np.mean(u_all >= u_hi - 1e-3))
        active = {}
        for row in sol.active(tol=1e-5):
            key = f"{row.label.name} ({row.label.phase})" if hasattr(row, "label") else str(row)
            active[key] = active.get(key, 0) + 1
        top = ", ".join(f"{k}: {n} nodes" for k, n in sorted(active.items(), key=lambda kv: -kv[1])[:4])
        return None, (f"{prob.name}: infeasible: {why}. Relaxed problem ({duration:g} s of measurement): the smallest "
                      f"achievable max |dp| is {band:.1f} Pa (> dp_max {prob.limits.dp_max_pa:g} Pa); the voltage is at "
                      f"its upper bound at {100 * at_max:.0f} % of the mesh points; active constraints: {top or 'none'}")
