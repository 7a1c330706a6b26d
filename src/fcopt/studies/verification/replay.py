"""Replay of a run with an independent integrator: scipy's Radau IIA on the plant's right-hand side.

The replay takes the valve events of a CVODES run as given (the valve target is fixed between
them), so both integrators solve the same piecewise-smooth ODE and compare sample by sample.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fcopt.errors import SolverError
from fcopt.plant import Plant
from fcopt.problem import Problem
from fcopt.simulate import SimulationResult
from fcopt.simulate.metrics import WindowCriteria, measuring_window
from fcopt.simulate.simulator import output_series
from fcopt.simulate.series import event_segments


@dataclass(frozen=True)
class ReplayRun:
    """A run of scipy's ``solve_ivp`` on the plant's right-hand side, replaying given valve events.

    Attributes
    ----------
    t_s, x : output times and scaled states (one column per time).
    outputs : ``s_m``, ``v_m_per_s``, ``dp_pa``, ``valve_target`` on those times.
    window : its measuring window.
    n_rhs, n_jac, n_lu : right-hand side and Jacobian evaluations, LU decompositions.
    wall_time_s : wall time of the ``solve_ivp`` calls.
    """

    t_s: np.ndarray
    x: np.ndarray
    outputs: dict
    window: object
    n_rhs: int
    n_jac: int
    n_lu: int
    wall_time_s: float
    stop_time_s: float
    stop_reason: str = "replayed"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]

    @property
    def trajectory(self) -> "ReplayRun":
        """Itself (so that a replay compares like a :class:`SimulationResult`)."""
        return self

    @property
    def stats(self) -> dict:
        """Integrator statistics in the simulator's vocabulary."""
        return {"n_steps": 0, "n_rhs": self.n_rhs, "wall_time_s": self.wall_time_s}


def radau_functions(plant: Plant, schedule, p: np.ndarray) -> tuple[ca.Function, ca.Function]:
    """``(x, valve_target) -> xdot`` and its exact dense Jacobian.

    Built from ``plant.f`` with the parameters ``p`` and the schedule's values fixed.
    """
    x = ca.SX.sym("x", plant.nx)
    target = ca.SX.sym("valve_target")
    u_expr, q = schedule.expression(x[0], x[1])
    ode = plant.f(x, u_expr, ca.DM(p), target)
    ode = ca.substitute(ode, q, ca.SX(ca.DM(schedule.values())))
    rhs = ca.Function("radau_rhs", [x, target], [ode])
    jac = ca.Function("radau_jac", [x, target], [ca.densify(ca.jacobian(ode, x))])
    return rhs, jac


def radau_replay(problem: Problem, plant: Plant, schedule, reference: SimulationResult, *,
                 p: np.ndarray | None = None, rtol: float | None = None, atol: float | None = None,
                 functions: tuple[ca.Function, ca.Function] | None = None) -> ReplayRun:
    """Integrate with scipy's Radau IIA (order 5) through the valve events of ``reference``.

    Between events the valve target is fixed to the reference run's; outputs are on the
    reference's sample times, so the two runs compare sample by sample. scipy gets the event
    times for free, which favours it in a timing comparison.
    """
    from scipy.integrate import solve_ivp

    p = plant.parameters(problem) if p is None else p
    opts = reference.options
    rtol = opts.rtol if rtol is None else rtol
    atol = opts.atol if atol is None else atol
    rhs, jac = functions or radau_functions(plant, schedule, p)
    tr = reference.trajectory
    t_ref = np.asarray(tr.t_s)
    x = np.asarray(reference.initial.x, dtype=float).copy()
    ts, xs, targets = [], [], []
    n_rhs = n_jac = n_lu = 0
    wall = 0.0
    for a, b, target in event_segments(tr):
        inside = t_ref[(t_ref > a) & (t_ref < b)]
        t_eval = np.unique(np.r_[a, inside, b])
        t0 = time.perf_counter()
        sol = solve_ivp(lambda _t, y, g=target: np.asarray(rhs(y, g)).ravel(), (a, b), x, method="Radau",
                        t_eval=t_eval, rtol=rtol, atol=atol, jac=lambda _t, y, g=target: np.asarray(jac(y, g)))
        wall += time.perf_counter() - t0
        if sol.status != 0:
            raise SolverError(f"scipy Radau failed between {a:g} and {b:g} s: {sol.message}")
        n_rhs, n_jac, n_lu = n_rhs + sol.nfev, n_jac + sol.njev, n_lu + sol.nlu
        ts.append(sol.t)
        xs.append(sol.y)
        targets.append(np.full(sol.t.size, target))
        x = sol.y[:, -1].copy()
    t = np.concatenate(ts)
    xx = np.hstack(xs)
    valve_targets = np.concatenate(targets)
    outputs = output_series(plant, schedule, xx, p, valve_targets)
    outputs.update(t_s=t, valve_target=valve_targets)
    window = measuring_window(outputs, WindowCriteria.from_problem(problem, plant.nominal_mass_flow_kg_per_s))
    return ReplayRun(t_s=t, x=xx, outputs=outputs, window=window, n_rhs=n_rhs, n_jac=n_jac, n_lu=n_lu,
                     wall_time_s=wall, stop_time_s=float(t[-1]))


__all__ = ["ReplayRun", "radau_functions", "radau_replay"]
