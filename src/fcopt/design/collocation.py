"""The measuring-time problem by direct collocation (on the generic :mod:`fcopt.ocp` layer).

Three phases, one per state of the check valve's hysteresis, so the optimiser uses the same
switched plant model as the simulator (no smoothed valve):

1. ``release``: valve open (target 1), from the steady initial state; ``dp >= close_dp`` on
   the way, and the phase ends where dp reaches ``close_dp`` (the valve's closing event).
2. ``accelerate``: valve closed; ``dp <= open_dp`` (it stays closed).
3. ``measure``: ``|dp| <= dp_max - margin`` and ``s <= s_max``; its duration is maximised.

The control is the inverter voltage, piecewise linear and continuous, within the inverter's
range and slew limit. All durations are free (carried per interval, so the KKT system stays
banded). Rig coefficients and the initial state are NLP parameters: one built solver serves
every parameter set with the same structure (``fcopt.ocp`` caches compiled solvers).

The optimisation runs on a coarse grid (2 cells per cylinder volume, 2 pipe cells) and every
optimum is verified by simulation on the problem's grid (:mod:`fcopt.design.verification`):
that is what decides. The margin (default 4 Pa) keeps the fine-grid, between-node dp inside
the 50 Pa band.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any, Callable

import casadi as ca
import numpy as np

from fcopt import ocp
from fcopt.design.baselines import best_constant_voltage
from fcopt.design.runs import RigRuns
from fcopt.design.shapes import PeakReturnRamp
from fcopt.errors import InfeasibleError, OptionError
from fcopt.plant import PlantConfig, build_plant, steady_initial_state
from fcopt.problem import Problem
from fcopt.simulate import ConstantVoltage, SimulationOptions, VoltageProfile

#: IPOPT settings that worked on this problem (DESIGN.md §7): monotone barrier from a good
#: guess, small initial mu and bound push so the feasible guess is not pushed away.
IPOPT_OPTIONS = {"mu_strategy": "monotone", "mu_init": 1e-3, "bound_push": 1e-4, "bound_frac": 1e-4,
                 "tol": 1e-8, "max_iter": 400}

DEFAULTS = {
    "cells_per_volume": 2,
    "cells_pipe": 2,
    "margin_pa": 4.0,
    "intervals_release": 16,
    "intervals_accelerate": 8,
    "intervals_measure": 50,
    "measure_start_fraction": 0.15,
    "measure_start_intervals": 20,
    "degree": 3,
    "scheme": "radau",
    "linear_solver": "mumps",
    "jit": False,
    "max_refinements": 2,
}


@dataclass(frozen=True)
class CollocationResult:
    """The collocation optimum before verification on the problem grid.

    Attributes
    ----------
    profile_time : optimal voltage by time (knots at the mesh points).
    predicted_measuring_time_s : the optimiser's measuring time (duration of ``measure``).
    durations_s : durations of release, accelerate, measure.
    max_abs_dp_between_nodes_pa : largest |dp| of the collocation polynomials in the
        measuring phase, sampled between the nodes.
    stats : JSON-safe solver statistics and settings.
    """

    profile_time: VoltageProfile
    predicted_measuring_time_s: float
    durations_s: tuple[float, float, float]
    max_abs_dp_between_nodes_pa: float
    stats: dict


class MeasuringTimeOCP:
    """The transcribed measuring-time problem for one plant structure.

    Parameters
    ----------
    problem : the problem (its grid is replaced by the optimisation grid).
    settings : see :data:`DEFAULTS`.
    meshes : interval fractions per phase (default from the settings).
    """

    def __init__(self, problem: Problem, settings: dict, meshes: list | None = None,
                 relaxed_duration_s: float | None = None, plant=None):
        self.problem = problem
        self.settings = settings
        self.relaxed = relaxed_duration_s is not None
        cfg = replace(PlantConfig.from_problem(problem), cells_per_volume=settings["cells_per_volume"],
                      cells_pipe=settings["cells_pipe"])
        # a plant of the same structure (e.g. the coarse simulations') is reused, not rebuilt
        if plant is None or (plant.config.cells_per_volume, plant.config.cells_pipe) != (
                cfg.cells_per_volume, cfg.cells_pipe):
            plant = build_plant(problem, cfg)
        self.plant = plant
        self.p = plant.parameters(problem)
        names = plant.parameter_names
        self._i_close = names.index("check_valve.close_dp_pa")
        self._i_open = names.index("check_valve.open_dp_pa")
        nx = plant.nx
        # --- declarations ------------------------------------------------------------------
        states = []
        for st in plant.states:
            lo, hi = -np.inf, np.inf
            if st.name == "s":
                lo, hi = -0.5 * problem.cylinder.dead_length_m, problem.cylinder.stroke_m
            elif st.name == "v":
                lo, hi = -1.0, 3.0
            states.append(ocp.State(st.name, unit=st.unit, description=st.description, lower=lo, upper=hi))
        inv = problem.inverter
        controls = [ocp.Control("u", unit="V", description="inverter control voltage", lower=inv.min_voltage_v,
                                upper=inv.max_voltage_v, ref0=inv.min_voltage_v, ref=inv.max_voltage_v,
                                rate=inv.slew_rate_v_per_s)]
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u")
        p = ca.SX.sym("p", self.p.size)
        f_open = ca.Function("plant_valve_open", [x, u, p], [plant.f(x, u, p, 1.0)])
        f_closed = ca.Function("plant_valve_closed", [x, u, p], [plant.f(x, u, p, 0.0)])
        dp = plant.dp(x, p)
        dp_max = problem.limits.dp_max_pa - settings["margin_pa"]
        if dp_max <= 0:
            raise OptionError(f"margin_pa {settings['margin_pa']:g}: must be below [limits] dp_max_pa "
                              f"{problem.limits.dp_max_pa:g}")
        self.dp_solve_pa = dp_max
        g_rel = ca.Function("valve_open_dp", [x, u, p], [(dp - p[self._i_close]) / 100.0])
        g_acc = ca.Function("valve_closed_dp", [x, u, p], [(dp - p[self._i_open]) / 100.0])
        s_max = problem.cylinder.end_of_measurement_m
        n_p = self.p.size
        if self.relaxed:
            # diagnosis: the band half-width b is a decision variable (the last entry of the
            # parameter vector), the measuring phase has a fixed duration, b is minimised
            pe = ca.SX.sym("p_ext", n_p + 1)
            f_open = ca.Function("plant_valve_open", [x, u, pe], [plant.f(x, u, pe[:n_p], 1.0)])
            f_closed = ca.Function("plant_valve_closed", [x, u, pe], [plant.f(x, u, pe[:n_p], 0.0)])
            dp_e = plant.dp(x, pe[:n_p])
            g_rel = ca.Function("valve_open_dp", [x, u, pe], [(dp_e - pe[self._i_close]) / 100.0])
            g_acc = ca.Function("valve_closed_dp", [x, u, pe], [(dp_e - pe[self._i_open]) / 100.0])
            # the valve must stay closed too: above open_dp it would reopen (the phase's model)
            g_meas = ca.Function("band", [x, u, pe], [ca.vertcat((dp_e - pe[n_p]) / problem.limits.dp_max_pa,
                                                                 (dp_e + pe[n_p]) / problem.limits.dp_max_pa,
                                                                 x[plant.index["s"]],
                                                                 (dp_e - pe[self._i_open]) / 100.0)])
            band_bounds = dict(lower=[-np.inf, 0.0, -np.inf, -np.inf], upper=[0.0, np.inf, s_max, 0.0])
        else:
            g_meas = ca.Function("band", [x, u, p], [ca.vertcat(dp / problem.limits.dp_max_pa, x[plant.index["s"]])])
            band_bounds = dict(lower=[-dp_max / problem.limits.dp_max_pa, -np.inf],
                               upper=[dp_max / problem.limits.dp_max_pa, s_max])
        if meshes is None:
            n_start = settings["measure_start_intervals"]
            n_rest = settings["intervals_measure"] - n_start
            frac = settings["measure_start_fraction"]
            meshes = [settings["intervals_release"], settings["intervals_accelerate"],
                      np.r_[np.full(n_start, frac / n_start), np.full(n_rest, (1 - frac) / n_rest)]]
        self.meshes = meshes
        phases = [
            ocp.Phase("release", ocp.Duration(0.02, 5.0, 0.6), meshes[0], dynamics=f_open, runtime_initial=True,
                      path=[ocp.PathConstraint("valve open: dp >= close_dp", g_rel, lower=0.0, unit="100 Pa")]),
            ocp.Phase("accelerate", ocp.Duration(1e-3, 5.0, 0.1), meshes[1], dynamics=f_closed,
                      path=[ocp.PathConstraint("valve closed: dp <= open_dp", g_acc, upper=0.0, unit="100 Pa")]),
            ocp.Phase("measure", ocp.Duration.fixed(relaxed_duration_s) if self.relaxed else
                      ocp.Duration(0.05, 60.0, 3.0), meshes[2], dynamics=f_closed, path_at_ends=True,
                      path=[ocp.PathConstraint("band", g_meas, **band_bounds)]),
        ]
        params = [ocp.RuntimeParameter(k, value=float(v)) for k, v in zip(names, self.p)]
        if self.relaxed:
            params.append(ocp.Parameter("band_pa", unit="Pa", lower=0.0, upper=1e5, ref=100.0, guess=200.0))
        i_close = self._i_close

        def valve_closes(sym):
            xf = sym.final("release")
            return (plant.dp(xf, sym.p[:n_p]) - sym.p[i_close]) / 100.0

        if self.relaxed:
            objective = lambda sym: sym.parameter("band_pa") / problem.limits.dp_max_pa  # noqa: E731
        else:
            objective = lambda sym: -sym.duration("measure")  # noqa: E731
        self.ocp = ocp.OCP(states, controls, f_closed, phases, parameters=params,
                           objective=objective,
                           boundary=[ocp.BoundaryConstraint("valve closes at close_dp", valve_closes)],
                           control_form="linear", degree=settings["degree"], scheme=settings["scheme"])
        t0 = time.perf_counter()
        # structured exact derivatives (per-interval SX blocks, 0.3 s to build) unless the
        # compiled, cached NLP is asked for (--jit)
        self.nlp = self.ocp.build(linear_solver=settings["linear_solver"], ipopt_options=IPOPT_OPTIONS,
                                  jit=settings["jit"], derivatives="mx" if settings["jit"] else "structured")
        self.build_time_s = time.perf_counter() - t0
        self._dp_fun = ca.Function("dp", [x, p], [dp])

    def solve(self, x0: np.ndarray, guess, callback=None):
        """Solve for the initial state ``x0`` (scaled) from ``guess``."""
        return self.nlp.solve(x0=x0, guess=guess, callback=callback)

    def profile(self, sol) -> VoltageProfile:
        """The optimal control as a profile by time (mesh-point knots, end held)."""
        t = np.concatenate([ph.control_time for ph in sol.phases])
        u = np.concatenate([ph.controls[:, 0] for ph in sol.phases])
        order = np.argsort(t, kind="stable")
        t, u = t[order], u[order]
        keep = np.r_[True, np.diff(t) > 1e-12]
        t, u = t[keep], u[keep]
        end = max(self.problem.simulation.duration_s, float(t[-1]) + 1e-3)
        return VoltageProfile(by="time", knots=tuple(np.r_[t, end]), voltages_v=tuple(np.r_[u, u[-1]]))

    def dp_between_nodes(self, sol, samples_per_interval: int = 10) -> float:
        """Largest |dp| of the collocation polynomials inside the measuring phase."""
        ph = sol.phase("measure")
        k = np.arange(ph.n_intervals)
        tau = (np.arange(samples_per_interval) + 0.5) / samples_per_interval
        t = (ph.mesh_time[k][:, None] + tau[None, :] * np.diff(ph.mesh_time)[:, None]).ravel()
        xs = ph.state(t)
        dp = np.array(self._dp_fun.map(t.size)(xs.T, self.p)).ravel()
        return float(np.max(np.abs(dp)))


def _guess_from(runs: RigRuns, schedule) -> tuple[Any, float] | None:
    """A collocation guess from a simulation: trajectory, phase durations, its window."""
    res = runs.run(schedule)
    tr = res.trajectory
    target = tr["valve_target"]
    switches = np.nonzero(np.diff(target) != 0)[0]
    w = res.window
    if switches.size == 0 or w.duration_s <= 0:
        return None
    t_close = float(tr.t_s[switches[0]])
    if w.start_s <= t_close:
        return None
    xs, ts, us = tr.x, tr.t_s, tr["u_v"]

    def trajectory(t):
        return np.array([np.interp(t, ts, xs[i]) for i in range(xs.shape[0])]), [float(np.interp(t, ts, us))]

    guess = ocp.Guess(trajectory=trajectory, durations=[t_close, max(w.start_s - t_close, 2e-3), w.duration_s])
    return guess, w.duration_s


def candidate_guesses(runs: RigRuns, u_best_v: float):
    """Schedules to start from: the best constant voltage and peak-return-ramp shapes near it."""
    slew = runs.problem.inverter.slew_rate_v_per_s
    inv = runs.problem.inverter
    clip = lambda u: float(min(max(u, inv.min_voltage_v), inv.max_voltage_v))  # noqa: E731
    yield ConstantVoltage(u_best_v)
    for peak, drop in ((0.8, 0.2), (0.5, 0.1), (1.2, 0.3)):
        yield PeakReturnRamp(clip(u_best_v + peak), 0.45, 0.55, clip(u_best_v - drop), 0.04, slew)


def check_options(options: dict) -> dict:
    """Validate collocation options (names, linear solver) before any work; return settings."""
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise OptionError(f"collocation: unknown option(s) {', '.join(sorted(unknown))}; known: "
                          f"{', '.join(DEFAULTS)}")
    settings = {**DEFAULTS, **options}
    settings["linear_solver"] = ocp.check_linear_solver(settings["linear_solver"])
    if not 0 <= float(settings["margin_pa"]):
        raise OptionError(f"margin_pa: expected a value >= 0, got {settings['margin_pa']!r}")
    return settings


class CollocationSession:
    """Solve, then refine on request: the optimiser side of optimize's verify-refine loop.

    Parameters
    ----------
    problem : the problem.
    best_voltage_v : best constant voltage (centre of the candidate guesses).
    progress : callback(stage, info).
    options : see :data:`DEFAULTS`.
    """

    def __init__(self, problem: Problem, *, best_voltage_v: float | None = None,
                 progress: Callable[[str, dict], None] | None = None, coarse_runs: RigRuns | None = None,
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

    def _hook(self, info):
        self.say("ipopt", {"iter": info.iteration, "objective": info.objective, "inf_pr": info.inf_pr,
                           "inf_du": info.inf_du, "mu": info.mu})

    def _build(self, settings, meshes=None, relaxed_duration_s=None) -> MeasuringTimeOCP:
        self.say("collocation", {"message": "building the NLP" + (
            " (JIT: the first build of a structure compiles for ~2-3 min, then it is cached)"
            if settings["jit"] else "")})
        reuse = self._coarse_runs.plant if self._coarse_runs is not None else None
        mt = MeasuringTimeOCP(self.problem, settings, meshes, relaxed_duration_s=relaxed_duration_s, plant=reuse)
        self.build_time_s += mt.build_time_s
        return mt

    def _solve(self, mt: MeasuringTimeOCP, guess):
        sol = mt.solve(self.init_x, guess, callback=self._hook)
        if sol.stats.status == "User_Requested_Stop":   # only Ctrl-C stops IPOPT here
            raise KeyboardInterrupt
        self.solve_time_s += sol.stats.solve_time
        self.iterations += sol.stats.iterations
        return sol

    def first(self) -> CollocationResult:
        """Build, find a guess by simulation, solve."""
        prob, settings = self.problem, self.settings
        self.mt = self._build(settings)
        cr = self._coarse_runs
        if cr is not None and (cr.plant.config.cells_per_volume, cr.plant.config.cells_pipe) == (
                settings["cells_per_volume"], settings["cells_pipe"]):
            self.opt_runs = cr
        else:
            self.opt_runs = RigRuns(prob, cells_per_volume=settings["cells_per_volume"],
                                    cells_pipe=settings["cells_pipe"], options=SimulationOptions.from_problem(prob))
        best_u = (self.best_voltage_v if self.best_voltage_v is not None
                  else best_constant_voltage(self.opt_runs).voltage_v)
        candidates = []
        for sched in candidate_guesses(self.opt_runs, best_u):
            g = _guess_from(self.opt_runs, sched)
            if g is not None:
                candidates.append((g[1], g[0], sched))
        init = steady_initial_state(self.mt.plant, self.mt.p, s0_m=prob.cylinder.start_position_m)
        self.init_x = init.x
        if candidates:
            candidates.sort(key=lambda c: -c[0])
            guess_time, guess, guess_sched = candidates[0]
            described = guess_sched.describe()
        else:
            # no simulated schedule holds the band: find a feasible start with the relaxed
            # problem (band half-width minimised over a short measuring phase); if even that
            # needs more than the band, the request is infeasible
            why = (f"no start-up holds |dp| <= {prob.limits.dp_max_pa:g} Pa in simulation (best constant voltage "
                   f"{best_u:.3f} V and peak-return-ramp shapes near it)")
            relaxed, message = self.relaxed(why, best_u)
            if relaxed is None:
                raise InfeasibleError(message)
            guess, guess_time = relaxed, float(relaxed.durations[2])
            described = f"relaxed problem (band half-width {relaxed.parameters['band_pa']:.2f} Pa)"
        self.guess_info = {"guess": described, "guess_measuring_time_s": guess_time}
        self.say("collocation", {"message": f"solving (guess: {described}, {guess_time:.3f} s)"})
        self.sol = self._solve(self.mt, guess)
        if not self.sol.stats.success:
            why = (f"IPOPT did not converge ({self.sol.stats.status}); most violated: "
                   f"{'; '.join(str(r) for r in self.sol.violations(3))}")
            raise InfeasibleError(self.relaxed(why, best_u)[1])
        return self._result()

    def can_refine(self) -> bool:
        """True while refinements are left."""
        return self.refinements < self.settings["max_refinements"]

    def refine(self, reason: str) -> CollocationResult:
        """Split the intervals with the largest between-node errors, widen the margin by 1 Pa,
        and re-solve warm-started from the previous solution."""
        self.refinements += 1
        errs = ocp.mesh_errors(self.mt.nlp, self.sol)
        meshes = []
        for ph, err in zip(self.mt.ocp.phases, errs):
            measure = np.maximum(err.defect, err.path)
            # split the worst quarter of the intervals (at least one) in two
            n_split = max(1, int(0.25 * measure.size))
            worst = set(np.argsort(measure)[-n_split:].tolist())
            parts = []
            for k, f in enumerate(ph.mesh):
                parts.extend([f / 2, f / 2] if k in worst else [f])
            meshes.append(np.asarray(parts))
        settings = dict(self.settings)
        settings["margin_pa"] = self.mt.settings["margin_pa"] + 1.0
        self.say("collocation", {"message": f"refining ({reason})"})
        previous = self.sol
        self.mt = self._build(settings, meshes)
        self.sol = self._solve(self.mt, previous)
        if not self.sol.stats.success:
            raise InfeasibleError(f"{self.problem.name}: re-solve after refinement failed ({self.sol.stats.status})")
        return self._result(reason)

    def _result(self, reason: str = "") -> CollocationResult:
        mt, sol = self.mt, self.sol
        dp_nodes = mt.dp_between_nodes(sol)
        self.history.append({
            "intervals": [ph.n_intervals for ph in mt.ocp.phases], "margin_pa": mt.settings["margin_pa"],
            "status": sol.stats.status, "iterations": sol.stats.iterations,
            "predicted_measuring_time_s": float(sol.durations[2]), "max_abs_dp_between_nodes_pa": dp_nodes,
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
            "predicted_measuring_time_s": float(sol.durations[2]),
            "durations_s": [float(d) for d in sol.durations],
            "max_abs_dp_between_nodes_pa": dp_nodes,
            "dp_solve_limit_pa": mt.dp_solve_pa,
            **self.guess_info,
            "history": list(self.history),
            "settings": dict(mt.settings) | {"ipopt": IPOPT_OPTIONS},
            "discretisation": {"optimisation_cells_per_volume": mt.settings["cells_per_volume"],
                               "optimisation_cells_pipe": mt.settings["cells_pipe"],
                               "intervals": [ph.n_intervals for ph in mt.ocp.phases],
                               "degree": mt.settings["degree"], "scheme": mt.settings["scheme"],
                               "derivatives": mt.nlp.derivatives,
                               "verification_cells_per_volume": self.problem.grid.cells_per_volume},
        }
        return CollocationResult(profile_time=mt.profile(sol), predicted_measuring_time_s=float(sol.durations[2]),
                                 durations_s=tuple(float(d) for d in sol.durations),
                                 max_abs_dp_between_nodes_pa=dp_nodes, stats=stats)

    def relaxed(self, why: str, best_u: float):
        """The relaxed problem: the smallest achievable max |dp| over a short measurement.

        Solves the same three phases with a measuring phase of fixed length (0.5 s), the band
        half-width as the decision variable (minimised) and the valve closed. Returns (solution,
        message): the solution when the band fits within dp_max - margin (a feasible start for
        the real problem), else (None, a diagnosis with the smallest band and the active
        constraints).
        """
        prob = self.problem
        duration = 0.5
        full = self.opt_runs.run(ConstantVoltage(prob.inverter.max_voltage_v)).trajectory
        v_gas = float(full["gas_velocity_m_per_s"][0])
        v_peak = float(np.max(full["v_m_per_s"]))
        speed = (f"at the highest voltage ({prob.inverter.max_voltage_v:g} V) the piston peaks at {v_peak:.3f} m/s "
                 f"against a gas velocity of {v_gas:.3f} m/s")
        why = f"{why}; {speed}"
        try:
            mt = self._build(self.settings, relaxed_duration_s=duration)
            res = self.opt_runs.run(ConstantVoltage(best_u))
            tr = res.trajectory
            switches = np.nonzero(np.diff(tr["valve_target"]) != 0)[0]
            t_close = float(tr.t_s[switches[0]]) if switches.size else 0.3
            xs, ts, us = tr.x, tr.t_s, tr["u_v"]

            def trajectory(t):
                return np.array([np.interp(t, ts, xs[i]) for i in range(xs.shape[0])]), [float(np.interp(t, ts, us))]

            guess = ocp.Guess(trajectory=trajectory, durations=[t_close, 0.5, duration],
                              parameters={"band_pa": float(np.max(np.abs(tr["dp_pa"])))})
            sol = self._solve(mt, guess)
        except Exception as exc:  # the diagnosis must not hide the original reason
            return None, f"{prob.name}: infeasible: {why}; the relaxed problem could not be solved either ({exc})"
        if not sol.stats.success:
            return None, (f"{prob.name}: infeasible: {why}. Even the relaxed problem ({duration:g} s of measurement with "
                    f"the band half-width free and the valve closed) has no solution ({sol.stats.status}): no profile "
                    f"keeps dp below open_dp, the check valve would keep reopening")
        band = sol.parameters["band_pa"]
        if band <= self.mt.dp_solve_pa:
            return sol, ""
        u_all = np.concatenate([ph.controls[:, 0] for ph in sol.phases])
        at_max = float(np.mean(u_all >= prob.inverter.max_voltage_v - 1e-3))
        active = {}
        for row in sol.active(tol=1e-5):
            key = f"{row.label.name} ({row.label.phase})" if hasattr(row, "label") else str(row)
            active[key] = active.get(key, 0) + 1
        top = ", ".join(f"{k}: {n} nodes" for k, n in sorted(active.items(), key=lambda kv: -kv[1])[:4])
        return None, (f"{prob.name}: infeasible: {why}. Relaxed problem ({duration:g} s of measurement): the smallest "
                f"achievable max |dp| is {band:.1f} Pa (> dp_max {prob.limits.dp_max_pa:g} Pa); the voltage is at its "
                f"upper bound at {100 * at_max:.0f} % of the mesh points; active constraints: {top or 'none'}")
