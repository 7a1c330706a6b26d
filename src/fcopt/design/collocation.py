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
    shooting : always None (kept for the optimize summary).
    """

    profile_time: VoltageProfile
    predicted_measuring_time_s: float
    durations_s: tuple[float, float, float]
    max_abs_dp_between_nodes_pa: float
    stats: dict
    shooting: None = None


class MeasuringTimeOCP:
    """The transcribed measuring-time problem for one plant structure.

    Parameters
    ----------
    problem : the problem (its grid is replaced by the optimisation grid).
    settings : see :data:`DEFAULTS`.
    meshes : interval fractions per phase (default from the settings).
    """

    def __init__(self, problem: Problem, settings: dict, meshes: list | None = None):
        self.problem = problem
        self.settings = settings
        cfg = replace(PlantConfig.from_problem(problem), cells_per_volume=settings["cells_per_volume"],
                      cells_pipe=settings["cells_pipe"])
        self.plant = plant = build_plant(problem, cfg)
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
        g_meas = ca.Function("band", [x, u, p], [ca.vertcat(dp / problem.limits.dp_max_pa, x[plant.index["s"]])])
        s_max = problem.cylinder.end_of_measurement_m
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
            ocp.Phase("measure", ocp.Duration(0.05, 60.0, 3.0), meshes[2], dynamics=f_closed,
                      path=[ocp.PathConstraint("band", g_meas, lower=[-dp_max / problem.limits.dp_max_pa, -np.inf],
                                               upper=[dp_max / problem.limits.dp_max_pa, s_max])]),
        ]
        params = [ocp.RuntimeParameter(k, value=float(v)) for k, v in zip(names, self.p)]
        i_close = self._i_close

        def valve_closes(sym):
            xf = sym.final("release")
            return (plant.dp(xf, sym.p) - sym.p[i_close]) / 100.0

        self.ocp = ocp.OCP(states, controls, f_closed, phases, parameters=params,
                           objective=lambda sym: -sym.duration("measure"),
                           boundary=[ocp.BoundaryConstraint("valve closes at close_dp", valve_closes)],
                           control_form="linear", degree=settings["degree"], scheme=settings["scheme"])
        t0 = time.perf_counter()
        self.nlp = self.ocp.build(linear_solver=settings["linear_solver"], ipopt_options=IPOPT_OPTIONS,
                                  jit=settings["jit"], expand=not settings["jit"])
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


def solve_measuring_time(problem: Problem, *, runs: RigRuns | None = None, best_voltage_v: float | None = None,
                         progress: Callable[[str, dict], None] | None = None, **options) -> CollocationResult:
    """Maximise the measuring time by collocation; returns the optimum before verification.

    Options (see :data:`DEFAULTS`): cells_per_volume, cells_pipe, margin_pa, mesh sizes,
    degree, scheme, linear_solver, jit.
    """
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise OptionError(f"collocation: unknown option(s) {', '.join(sorted(unknown))}; known: "
                          f"{', '.join(DEFAULTS)}")
    settings = {**DEFAULTS, **options}
    ocp.check_linear_solver(settings["linear_solver"])
    say = progress or (lambda stage, info: None)
    t_all = time.perf_counter()
    say("collocation", {"message": "building the NLP"})
    mt = MeasuringTimeOCP(problem, settings)
    # guess: simulate candidate schedules on the optimisation grid, keep the longest window
    opt_runs = RigRuns(problem, cells_per_volume=settings["cells_per_volume"], cells_pipe=settings["cells_pipe"],
                       options=SimulationOptions.from_problem(problem))
    best_u = best_voltage_v if best_voltage_v is not None else best_constant_voltage(opt_runs).voltage_v
    candidates = []
    for sched in candidate_guesses(opt_runs, best_u):
        g = _guess_from(opt_runs, sched)
        if g is not None:
            candidates.append((g[1], g[0], sched))
    if not candidates:
        raise InfeasibleError(f"{problem.name}: no start-up holds |dp| <= {problem.limits.dp_max_pa:g} Pa in "
                              f"simulation (best constant voltage {best_u:.3f} V, peak-return-ramp shapes); "
                              f"the flow may be beyond what the motor can follow")
    candidates.sort(key=lambda c: -c[0])
    guess_time, guess, guess_sched = candidates[0]
    init = steady_initial_state(mt.plant, mt.p, s0_m=problem.cylinder.start_position_m)

    def hook(info):
        say("ipopt", {"iter": info.iteration, "objective": info.objective, "inf_pr": info.inf_pr,
                      "inf_du": info.inf_du, "mu": info.mu})

    say("collocation", {"message": f"solving (guess: {guess_sched.describe()}, {guess_time:.3f} s)"})
    sol = mt.solve(init.x, guess, callback=hook)
    iterations = sol.stats.iterations
    solve_time = sol.stats.solve_time
    history = [{"mesh": [len(m) if not isinstance(m, int) else m for m in mt.meshes],
                "status": sol.stats.status, "iterations": sol.stats.iterations,
                "measuring_time_s": float(sol.durations[2]), "max_abs_dp_between_nodes_pa": mt.dp_between_nodes(sol)}]
    if not sol.stats.success:
        raise InfeasibleError(f"{problem.name}: IPOPT did not converge ({sol.stats.status}); most violated: "
                              f"{'; '.join(str(r) for r in sol.violations(3))}")
    prof = mt.profile(sol)
    stats = {
        "method": "collocation",
        "status": sol.stats.status,
        "iterations": iterations,
        "build_time_s": mt.build_time_s,
        "solve_time_s": solve_time,
        "wall_time_s": time.perf_counter() - t_all,
        "n_variables": mt.nlp.n_variables,
        "n_constraints": mt.nlp.n_constraints,
        "predicted_measuring_time_s": float(sol.durations[2]),
        "durations_s": [float(d) for d in sol.durations],
        "max_abs_dp_between_nodes_pa": history[-1]["max_abs_dp_between_nodes_pa"],
        "dp_solve_limit_pa": mt.dp_solve_pa,
        "guess": guess_sched.describe(),
        "guess_measuring_time_s": guess_time,
        "history": history,
        "settings": {k: (v if not isinstance(v, np.ndarray) else v.tolist()) for k, v in settings.items()}
        | {"ipopt": IPOPT_OPTIONS},
        "discretisation": {"optimisation_cells_per_volume": settings["cells_per_volume"],
                           "optimisation_cells_pipe": settings["cells_pipe"],
                           "intervals": [len(np.atleast_1d(m)) if not isinstance(m, int) else m for m in mt.meshes],
                           "degree": settings["degree"], "scheme": settings["scheme"],
                           "verification_cells_per_volume": problem.grid.cells_per_volume},
    }
    return CollocationResult(profile_time=prof, predicted_measuring_time_s=float(sol.durations[2]),
                             durations_s=tuple(float(d) for d in sol.durations),
                             max_abs_dp_between_nodes_pa=history[-1]["max_abs_dp_between_nodes_pa"], stats=stats)
