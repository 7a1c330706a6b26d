"""Continuation along the flow: one built measuring-time NLP serves a chain of flows.

The rig's coefficients, the nozzle's volume flow and the initial state are runtime parameters
of :class:`fcopt.design.collocation.MeasuringTimeOCP`, so a chain of operating points that
differ only in the flow shares one build (:meth:`MeasuringTimeOCP.retarget` changes the
parameters and the one flow-dependent bound). Each point starts from its solved neighbour
(:class:`WarmStart`: the neighbour's optimal voltage scaled by the flow ratio, simulated); the
first point of a chain, and any point whose warm start fails, starts cold from simulated
start-ups as :func:`fcopt.design.optimize.optimize_problem` does.

Where the start-ups of a point reopen the check valve, the chain builds the NLP with that
many reopening phases once (:meth:`FlowChain.ocp`); a continued point takes the phases of its
neighbour's optimum.

The chain is built at its reference flow, the lowest of the chain: its measuring phase has the
most intervals (the window is longest there), so the mesh is fine enough at every flow of the
chain. Every optimum is verified by simulation on the point's own problem grid; a point whose
continued optimum fails verification is solved again cold, with the mesh refinement of
:class:`fcopt.design.session.CollocationSession`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from fcopt.design.baselines import (BestConstantVoltage, KinematicBound, best_constant_voltage, kinematic_bound,
                                    reported_on, usable_voltage_range)
from fcopt.design.collocation import CollocationSettings, MeasuringTimeOCP
from fcopt.design.session import (CollocationSession, candidate_guesses, choose_start, reopening_note,
                                  start_from_result)
from fcopt.design.runs import RigSimulations
from fcopt.design.verification import VerificationReport, verify_profile
from fcopt.errors import InfeasibleError
from fcopt.problem import Problem, with_values
from fcopt.simulate import ConstantVoltage, SimulationOptions, SimulationResult, VoltageProfile

#: Half-width (V) of the best-constant search around the neighbour's best voltage scaled by the
#: flow ratio (the piston's velocity is about proportional to the voltage): the measuring
#: time is non-zero on a band a few tenths of a volt wide, this holds it with room to spare.
NEIGHBOUR_VOLTAGE_HALF_WIDTH_V = 0.3

#: IPOPT options of a chain over :data:`fcopt.design.collocation.IPOPT_OPTIONS`: none. Options
#: that cut a continued solve's iterations at single points change the path enough to land in
#: neighbouring local optima along the chain: ``perturb_dec_fact`` 0.1 (the Hessian
#: regularisation lowered faster after an inertia correction of ~1e8) took 65, 97 iterations at
#: 110, 120 m3/h from the 100 m3/h optimum down to 45, 63 at the same optimum, but along the
#: benchmark's chain it ended 7e-3 to 1.7e-2 s away from the cold start's optimum at every point,
#: with no fewer iterations in all.
CHAIN_IPOPT_OPTIONS: dict = {}


@dataclass(frozen=True)
class WarmStart:
    """A solved neighbour, as the start of the next point of a chain.

    The next point starts from the neighbour's optimal voltage by time, scaled by the flow
    ratio (the piston's velocity is about proportional to the voltage, and the gas velocity
    to the flow), simulated on the chain's plant: a start that satisfies the dynamics exactly
    and holds nearly the neighbour's window. (The neighbour's collocation states themselves are
    a worse start: at the new flow their dp lies far outside the band; IPOPT then needs more
    iterations than from the simulated start-ups of a cold start.)

    Attributes
    ----------
    flow_m3_per_h : the neighbour's flow.
    knots_s, voltages_v : its optimal voltage by time.
    best_voltage_v : its best constant voltage (centre of the next search).
    reopenings : the valve reopenings of its optimum's start-up (the phases of the next solve).
    """

    flow_m3_per_h: float
    knots_s: tuple[float, ...]
    voltages_v: tuple[float, ...]
    best_voltage_v: float
    reopenings: int = 0

    def schedule(self, problem: Problem) -> VoltageProfile:
        """The predicted profile at ``problem``'s flow (within the usable voltage range)."""
        lo, hi = usable_voltage_range(problem)
        ratio = problem.flow.flow_m3_per_h / self.flow_m3_per_h
        u = np.clip(np.asarray(self.voltages_v) * ratio, lo, hi)
        return VoltageProfile(by="time", knots=tuple(self.knots_s), voltages_v=tuple(float(v) for v in u))

    def to_series(self) -> dict[str, np.ndarray]:
        """Arrays for a study's store (see :meth:`from_series`)."""
        return {"warm_knots_s": np.asarray(self.knots_s), "warm_voltages_v": np.asarray(self.voltages_v),
                "warm_scalars": np.asarray([self.flow_m3_per_h, self.best_voltage_v, self.reopenings])}

    @classmethod
    def from_series(cls, series: Mapping[str, np.ndarray]) -> "WarmStart | None":
        """The warm start stored by :meth:`to_series` (None if the series hold none)."""
        if "warm_knots_s" not in series:
            return None
        flow, u_best, *rest = (float(v) for v in series["warm_scalars"])
        return cls(flow, tuple(map(float, series["warm_knots_s"])), tuple(map(float, series["warm_voltages_v"])),
                   u_best, int(rest[0]) if rest else 0)


@dataclass(frozen=True)
class PointResult:
    """One operating point of a chain.

    Attributes
    ----------
    problem : the point's problem.
    status : "ok", "unverified" (an optimum that failed verification), "infeasible", or
        "failed" (the optimiser found no solution although the best constant voltage holds a
        window).
    message : the diagnosis (verification failure or infeasibility), empty if ok.
    best_constant : the best constant voltage (measuring time simulated on the problem grid).
    bound : the kinematic bound.
    measuring_time_s : the verified measuring time of the optimum (0 if infeasible).
    predicted_measuring_time_s : the optimiser's (nan if infeasible).
    verification : the verification report (None if infeasible).
    simulation : the optimum simulated on the problem grid (None if infeasible).
    profile_position : the optimum by piston position (None if infeasible).
    start : "continued" (from the neighbour), "cold" or "cold after ..." (the warm start failed).
    iterations, solve_time_s : IPOPT's, over the point's solves.
    wall_time_s : the whole point.
    warm : the warm start for the next point (None if infeasible).
    solver : statistics of the last solve (JSON-safe).
    """

    problem: Problem
    status: str
    message: str
    best_constant: BestConstantVoltage
    bound: KinematicBound
    measuring_time_s: float
    predicted_measuring_time_s: float
    verification: VerificationReport | None
    simulation: SimulationResult | None
    profile_position: VoltageProfile | None
    start: str
    iterations: int
    solve_time_s: float
    wall_time_s: float
    warm: WarmStart | None
    solver: dict


def _too_slow(problem: Problem, fine: RigSimulations, bound: KinematicBound) -> str:
    """The diagnosis if the piston cannot follow the gas at all, else "".

    At the highest voltage of the motor law (the most thrust at every velocity) the piston
    never reaches the gas velocity less the leakage at dp_max (the slowest a valid window
    allows): no profile holds the band, no optimisation is needed to say so.
    """
    if bound.bound_s > 0:
        return ""
    u_hi = usable_voltage_range(problem)[1]
    tr = fine.run(ConstantVoltage(u_hi)).trajectory
    v_gas = float(tr["gas_velocity_m_per_s"][0])
    v_peak = float(np.max(tr["v_m_per_s"]))
    leak = float(fine.plant.leak_volume_flow(problem.limits.dp_max_pa, v_gas, fine.p))
    v_min = v_gas * (1.0 - leak / (problem.flow.flow_m3_per_h / 3600.0))
    if v_peak >= v_min:
        return ""
    return (f"{problem.name}: infeasible: physical (motor velocity): at the highest voltage of the motor law "
            f"({u_hi:g} V) the piston peaks at {v_peak:.3f} m/s, below the {v_min:.3f} m/s it must reach (gas velocity "
            f"{v_gas:.3f} m/s less the leakage at dp_max): no profile can follow the gas")


def at_flow(problem: Problem, flow_m3_per_h: float) -> Problem:
    """The problem at another flow."""
    return with_values(problem, {"flow.flow_m3_per_h": float(flow_m3_per_h)}, origin="envelope flow")


class FlowChain:
    """The points of one chain of flows (same rig, inlet state and medium) on one built NLP.

    Parameters
    ----------
    reference : the problem the NLP is built for; its flow should be the chain's lowest
        (its mesh is then fine enough at every flow of the chain).
    settings : collocation settings.
    ipopt_options : IPOPT options of the chain's NLPs (default :data:`CHAIN_IPOPT_OPTIONS`).
    """

    def __init__(self, reference: Problem, settings: CollocationSettings | None = None,
                 ipopt_options: dict | None = None):
        self.reference = reference
        self.settings = settings or CollocationSettings()
        self.ipopt_options = dict(CHAIN_IPOPT_OPTIONS if ipopt_options is None else ipopt_options)
        t0 = time.perf_counter()
        self.mt = MeasuringTimeOCP(reference, self.settings, ipopt_options=self.ipopt_options)
        # by the number of valve reopenings of the start-up (built when a point needs one)
        self._mts = {0: self.mt}
        # the cold guesses must be states of the NLP's plant (its scaling is the build's), so they
        # are simulated with it, not with a plant built for the point
        self.runs = RigSimulations(reference, plant=self.mt.plant, options=SimulationOptions.from_problem(reference))
        self.build_time_s = time.perf_counter() - t0

    # ---- pieces -----------------------------------------------------------------------------
    def best_constant(self, problem: Problem, warm: WarmStart | None) -> tuple[BestConstantVoltage, RigSimulations]:
        """Best constant voltage on the optimisation grid, reported on the problem grid.

        With a neighbour the search covers its best voltage scaled by the flow ratio
        +- :data:`NEIGHBOUR_VOLTAGE_HALF_WIDTH_V`; if the best lies at an edge of that window
        (or holds no window) the whole usable range is searched.
        """
        self.runs.retarget(problem)
        best = None
        if warm is not None:
            centre = warm.best_voltage_v * problem.flow.flow_m3_per_h / warm.flow_m3_per_h
            lo, hi = usable_voltage_range(problem)
            a = max(lo, centre - NEIGHBOUR_VOLTAGE_HALF_WIDTH_V)
            b = min(hi, centre + NEIGHBOUR_VOLTAGE_HALF_WIDTH_V)
            if a < b:
                best = best_constant_voltage(self.runs, lower_v=a, upper_v=b)
                inner = (best.measuring_time_s > 0 and a + 0.02 < best.voltage_v < b - 0.02) or (
                    best.measuring_time_s > 0 and (a <= lo or b >= hi))
                if not inner:
                    best = None
        if best is None:
            best = best_constant_voltage(self.runs)
        # the point's figures are simulated on a plant built for it, as `fcopt optimize` does: one
        # retargeted from another flow keeps that flow's state scaling, which moves the measuring
        # time by up to ~3.5e-4 s (integrator error), more than continued and cold optima differ
        fine = RigSimulations(problem)
        return reported_on(best, fine), fine

    def _cold_guess(self, best_u: float):
        """The best simulated start-up near ``best_u`` (see :func:`fcopt.design.session.choose_start`)."""
        return choose_start(self.runs, candidate_guesses(self.runs, best_u))

    def ocp(self, reopenings: int = 0) -> MeasuringTimeOCP:
        """The chain's NLP for start-ups with ``reopenings`` of the check valve (built once)."""
        if reopenings not in self._mts:
            self._mts[reopenings] = MeasuringTimeOCP(self.reference, self.settings, plant=self.mt.plant,
                                                     ipopt_options=self.ipopt_options, reopenings=reopenings)
        return self._mts[reopenings]

    def solve(self, problem: Problem, guess, reopenings: int = 0):
        """Solve the chain's NLP (with ``reopenings``) at ``problem``'s flow from ``guess``."""
        mt = self.ocp(reopenings)
        mt.retarget(problem)
        self.runs.retarget(problem)
        return mt.solve(self.runs.initial.x, guess)

    # ---- a point ------------------------------------------------------------------------------
    def point(self, problem: Problem, warm: WarmStart | None = None, *, constant_only: bool = False) -> PointResult:
        """Best constant voltage, kinematic bound and the verified optimum at ``problem``'s flow.

        ``constant_only`` skips the optimisation (the headline's bisection of the constant
        voltage needs the best constant only).
        """
        t0 = time.perf_counter()
        best, fine = self.best_constant(problem, warm)
        bound = kinematic_bound(fine)
        common = dict(problem=problem, best_constant=best, bound=bound)
        if constant_only:
            return PointResult(**common, status="ok", message="", measuring_time_s=float("nan"),
                               predicted_measuring_time_s=float("nan"), verification=None, simulation=None,
                               profile_position=None, start="constant only", iterations=0, solve_time_s=0.0,
                               wall_time_s=time.perf_counter() - t0, warm=None, solver={})
        slow = _too_slow(problem, fine, bound)
        if slow:
            return PointResult(**common, status="infeasible", message=slow, measuring_time_s=0.0,
                               predicted_measuring_time_s=float("nan"), verification=None, simulation=None,
                               profile_position=None, start="not optimised (kinematics)", iterations=0,
                               solve_time_s=0.0, wall_time_s=time.perf_counter() - t0, warm=None, solver={})
        iterations, solve_time = 0, 0.0
        sol, start, k = None, "cold", 0
        if warm is not None:
            self.runs.retarget(problem)
            # the phases of the neighbour's optimum (with none, the usual three take any run that
            # has a window after the valve's first closing, as a cold start's guess does); the
            # predicted run's own reopenings where it cannot start those
            res = self.runs.run(warm.schedule(problem))
            g = start_from_result(self.runs, res, warm.reopenings)
            predicted_start = (g[0], g[1], None, warm.reopenings) if g is not None else choose_start(
                self.runs, [warm.schedule(problem)])
            if predicted_start is None:
                start = "cold (the neighbour's scaled profile holds no window here)"
            else:
                k = predicted_start[3]
                sol = self.solve(problem, predicted_start[0], k)
                iterations += sol.stats.iterations
                solve_time += sol.stats.solve_time
                start = "continued" + reopening_note(k)
                if not sol.stats.success:
                    start = f"cold after the warm start failed ({sol.stats.status})"
                    sol = None
        if sol is None:
            cold = self._cold_guess(best.voltage_v)
            if cold is not None:
                k = cold[3]
                if start == "cold":
                    start += reopening_note(k)
                sol = self.solve(problem, cold[0], k)
                iterations += sol.stats.iterations
                solve_time += sol.stats.solve_time
                if not sol.stats.success:
                    sol = None
        report = simulation = prof_pos = None
        if sol is not None:
            mt = self.ocp(k)
            profile = mt.profile(sol)
            predicted = float(sol.durations[-1])
            report, simulation, prof_pos = verify_profile(problem, profile, runs=fine,
                                                          predicted_measuring_time_s=predicted,
                                                          between_nodes_dp_pa=mt.dp_between_nodes(sol))
            solver = {"status": sol.stats.status, "iterations": sol.stats.iterations,
                      "n_variables": mt.nlp.n_variables, "intervals": [ph.n_intervals for ph in mt.ocp.phases],
                      "valve_reopenings": k, "reference_flow_m3_per_h": self.reference.flow.flow_m3_per_h,
                      "ipopt": dict(mt.ipopt_options)}
        if sol is None or not report.verified:
            # the production path at this point: its own mesh, guesses, relaxed start and refinement
            why = "no warm or simulated start converged" if sol is None else report.message
            start = f"{start}; cold session ({why})"
            try:
                out = self._session(problem, best, fine)
            except InfeasibleError as exc:
                # a constant voltage that holds a window is a feasible profile: then the point is
                # not infeasible, the optimiser failed on it
                status, message = "infeasible", str(exc)
                if best.measuring_time_s > 0:
                    status = "failed"
                    message = (f"{problem.name}: the optimiser failed, the point is not infeasible: the best constant "
                               f"voltage {best.voltage_v:.3f} V holds {best.measuring_time_s:.3f} s; {exc}")
                return PointResult(**common, status=status, message=message, measuring_time_s=0.0,
                                   predicted_measuring_time_s=float("nan"), verification=None, simulation=None,
                                   profile_position=None, start=start, iterations=iterations, solve_time_s=solve_time,
                                   wall_time_s=time.perf_counter() - t0, warm=None, solver={})
            report, simulation, prof_pos, predicted, session, session_profile = out
            iterations += session.iterations
            solve_time += session.solve_time_s
            solver = {"status": session.sol.stats.status, "iterations": session.iterations,
                      "n_variables": session.mt.nlp.n_variables, "refinements": session.refinements,
                      "valve_reopenings": session.mt.reopenings,
                      "intervals": [ph.n_intervals for ph in session.mt.ocp.phases]}
            profile = session_profile
        warm_next = WarmStart(problem.flow.flow_m3_per_h, tuple(profile.knots), tuple(profile.voltages_v),
                              best.voltage_v, int(solver["valve_reopenings"]))
        return PointResult(**common, status="ok" if report.verified else "unverified", message=report.message,
                           measuring_time_s=report.measuring_time_s, predicted_measuring_time_s=predicted,
                           verification=report, simulation=simulation, profile_position=prof_pos, start=start,
                           iterations=iterations, solve_time_s=solve_time, wall_time_s=time.perf_counter() - t0,
                           warm=warm_next, solver=solver)

    def _session(self, problem: Problem, best: BestConstantVoltage, fine: RigSimulations):
        session = CollocationSession(problem, best_voltage_v=best.voltage_v, **self.settings.to_dict())
        colloc = session.first()
        report, sim, prof_pos = verify_profile(problem, colloc.profile_time, runs=fine,
                                               predicted_measuring_time_s=colloc.predicted_measuring_time_s,
                                               between_nodes_dp_pa=colloc.max_abs_dp_between_nodes_pa)
        while not report.verified and session.can_refine():
            colloc = session.refine(report.message)
            report, sim, prof_pos = verify_profile(problem, colloc.profile_time, runs=fine,
                                                   predicted_measuring_time_s=colloc.predicted_measuring_time_s,
                                                   between_nodes_dp_pa=colloc.max_abs_dp_between_nodes_pa)
        return report, sim, prof_pos, colloc.predicted_measuring_time_s, session, colloc.profile_time


__all__ = ["CHAIN_IPOPT_OPTIONS", "FlowChain", "NEIGHBOUR_VOLTAGE_HALF_WIDTH_V", "PointResult", "WarmStart", "at_flow"]
