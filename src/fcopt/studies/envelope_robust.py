"""The robust stage of an envelope point (``fcopt envelope --robust``).

After a point's nominal optimum is verified: the scenario set (screened with the nominal
optimum by time, :func:`fcopt.design.scenarios.choose_scenarios`), the robust profile
(:func:`fcopt.design.robust.robust_optimum`), then a Monte Carlo over rigs drawn from the
point's ``[uncertainty]`` (:func:`fcopt.studies.montecarlo.draw_rigs`) of the robust profile
by position (the inverter's input) and, beside it, of the nominal optimum by position and the
best constant voltage.

Each point's Monte Carlo runs inside the point's case (in its worker, one simulation after the
other): the point, its robust profile and its percentiles are stored together and resume
together; the envelope's parallelism is over the points. The defaults are small, for a grid of
points: two scenarios (the nominal rig and the worse side of the top-ranked key), 30 draws.
A failed robust stage is a figure of the point (``robust_status``, ``robust_message``), not a
failure of the point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from fcopt.errors import FcoptError, InfeasibleError, InputError, OptionError, SolverError
from fcopt.problem import Problem

#: Envelope defaults: a K = 2 solve takes one to two minutes at a point of the prototype on a
#: shared machine (K = 8 about ten); with 30 draws the 5th percentile lies between the 2nd and
#: 3rd smallest of the draws (linear interpolation at rank 0.05 x 29 = 1.45).
DEFAULT_SCENARIOS = 2
DEFAULT_DRAWS = 30


@dataclass(frozen=True)
class RobustOptions:
    """Settings of the robust stage of every point (part of the points' case keys).

    Attributes
    ----------
    n_scenarios : K, rigs of the multi-scenario problem (nominal included).
    n_draws : Monte Carlo rigs per point.
    seed : seed of the draws (the same seed draws the same rigs at every point).
    spread : distance of the scenarios in standard uncertainties.
    compare : also the Monte Carlo of the nominal optimum and the best constant voltage.
    """

    n_scenarios: int = DEFAULT_SCENARIOS
    n_draws: int = DEFAULT_DRAWS
    seed: int = 0
    spread: float = 2.0
    compare: bool = True

    def __post_init__(self):
        if self.n_scenarios < 1:
            raise OptionError(f"--scenarios {self.n_scenarios}: expected at least 1")
        if self.n_draws < 1:
            raise OptionError(f"--draws {self.n_draws}: expected at least 1")
        if not self.spread > 0:
            raise OptionError(f"--spread {self.spread:g}: expected a value > 0 (standard uncertainties)")

    @classmethod
    def for_problem(cls, problem: Problem, *, n_scenarios: int = DEFAULT_SCENARIOS, n_draws: int = DEFAULT_DRAWS,
                    seed: int = 0, spread: float | None = None, compare: bool = True) -> "RobustOptions":
        """The options with the spread defaulting to ``[robust] scenario_spread``; checks that
        the problem has an ``[uncertainty]`` to draw from (one-line error otherwise)."""
        from fcopt.studies.uncertainty import uncertain_inputs

        uncertain_inputs(problem)
        return cls(int(n_scenarios), int(n_draws), int(seed),
                   float(problem.robust.scenario_spread if spread is None else spread), bool(compare))

    def to_dict(self) -> dict:
        """JSON-safe (the case key's part)."""
        return {"n_scenarios": self.n_scenarios, "n_draws": self.n_draws, "seed": self.seed,
                "spread": self.spread, "compare": self.compare}


def monte_carlo_in_process(problem: Problem, schedules: Mapping[str, tuple[str, Any]], n_draws: int, seed: int,
                           required_s: float):
    """Every schedule on the same ``n_draws`` rigs, simulated here on the problem's grid.

    The draws are :func:`fcopt.studies.montecarlo.draw_rigs`'s; a run the integrator cannot
    finish, a drawn rig the problem's checks refuse (two keys that together leave a law's
    range) or one without a steady initial state (the valve would chatter at rest) measures
    nothing (T = 0) and is counted, as in :func:`fcopt.studies.montecarlo.monte_carlo` on the
    engine.
    """
    from fcopt.studies.montecarlo import Distribution, draw_rigs
    from fcopt.studies.tasks import SimulateTask

    draws = draw_rigs(problem, n_draws, seed)
    rigs: list[Problem | None] = []
    for c in draws.cases:
        try:
            rigs.append(c.resolve(problem, origin="Monte Carlo draw"))
        except InputError:
            rigs.append(None)
    out = {}
    for label, (describe, schedule) in schedules.items():
        task = SimulateTask(schedule=schedule, series_step_s=0.0)
        t = np.zeros(len(rigs))
        failed = 0
        for i, rig in enumerate(rigs):
            if rig is None:
                failed += 1
                continue
            try:
                t[i] = float(task(rig).figures["measuring_time_s"])
            except (SolverError, InfeasibleError):   # InfeasibleError: a rig with no steady start
                failed += 1
        out[label] = Distribution(label, describe, t, failed, required_s)
    return out


def _empty(status: str, message: str) -> dict[str, Any]:
    return {"robust_status": status, "robust_message": message[:500], "robust_measuring_time_s": None,
            "robust_p5_s": None, "meets_required_robust": False}


def robust_point(problem: Problem, point, options: RobustOptions, collocation: Mapping[str, Any],
                 required_time_s: float) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The robust stage of one point: (figures, series).

    Parameters
    ----------
    problem : the point's problem.
    point : its :class:`fcopt.design.continuation.PointResult` (the nominal optimum).
    options : the stage's settings.
    collocation : collocation options of the envelope.
    required_time_s : T_req (for ``meets_required_robust`` and the share of the draws).

    ``robust_status`` is ``ok`` (verified), ``unverified`` (solved, the verification failed: its
    figures are kept and do not count for the headline), ``failed`` (no robust optimum: the
    message says why) or ``skipped`` (no verified nominal optimum to start from).
    """
    from fcopt.design.robust import choose_scenarios, robust_optimum
    from fcopt.design.collocation import check_options
    from fcopt.simulate import ConstantVoltage, VoltageProfile

    if point.status != "ok" or point.warm is None or point.profile_position is None:
        return _empty("skipped", f"no verified nominal optimum (status {point.status})"), {}
    t0 = time.perf_counter()
    nominal_time = VoltageProfile(by="time", knots=point.warm.knots_s, voltages_v=point.warm.voltages_v)
    try:
        settings = check_options(dict(collocation))
        scenarios = choose_scenarios(problem, options.n_scenarios, nominal_time, spread=options.spread,
                                     settings=settings)
        r = robust_optimum(problem, scenarios, reference_profiles=[nominal_time], options=dict(collocation))
    except (FcoptError, RuntimeError) as exc:   # CasADi raises RuntimeError
        out = _empty("failed", f"{type(exc).__name__}: {exc}")
        out["robust_wall_time_s"] = time.perf_counter() - t0
        return out, {}
    t_solve = time.perf_counter() - t0
    u_best = point.best_constant.voltage_v
    schedules = {"robust": ("robust optimum, profile by position", r.profile_position)}
    if options.compare:
        schedules["nominal"] = ("nominal optimum, profile by position", point.profile_position)
        schedules["best_constant"] = (f"best constant voltage {u_best:.4f} V", ConstantVoltage(u_best))
    mc = monte_carlo_in_process(problem, schedules, options.n_draws, options.seed, required_time_s)
    rob = mc["robust"]
    t_nom = float(r.checks[0].measuring_time_by_position_s)
    status = "ok" if r.verified else "unverified"
    figures: dict[str, Any] = {
        "robust_status": status,
        "robust_message": r.message[:500],
        "robust_measuring_time_s": t_nom,
        "robust_measuring_time_by_time_s": float(r.checks[0].measuring_time_by_time_s),
        "robust_predicted_measuring_time_s": float(r.predicted_measuring_time_s),
        "robust_min_scenario_measuring_time_s": float(r.min_scenario_measuring_time_s),
        "robust_p5_s": rob.p5,
        "robust_p50_s": rob.p50,
        "robust_share_required": rob.share_required,
        "robust_mc_failed": rob.n_failed,
        "nominal_p5_s": mc["nominal"].p5 if "nominal" in mc else None,
        "best_constant_p5_s": mc["best_constant"].p5 if "best_constant" in mc else None,
        "meets_required_robust": bool(status == "ok" and rob.p5 >= required_time_s),
        "robust_scenarios": "; ".join(s.name for s in scenarios.scenarios),
        "robust_iterations": int(r.solver.get("iterations", 0)),
        "robust_solve_wall_time_s": t_solve,
        "robust_wall_time_s": time.perf_counter() - t0,
    }
    series = {"robust_profile_s_m": np.asarray(r.profile_position.knots),
              "robust_profile_u_v": np.asarray(r.profile_position.voltages_v)}
    return figures, series


__all__ = ["DEFAULT_DRAWS", "DEFAULT_SCENARIOS", "RobustOptions", "monte_carlo_in_process", "robust_point"]
