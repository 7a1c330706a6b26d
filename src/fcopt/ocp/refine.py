"""Error-driven mesh refinement.

Three measures per interval, evaluated at the midpoints between collocation nodes
(:meth:`Collocation.test_points`) through the collocation polynomials:

- ``defect``: the dynamics residual ``|d/dt x_poly - f(x_poly, u, p, t)|`` times the interval
  length, over each state's defect scale: the state error (in scale units) the interval
  would accumulate. It scales as h^(d+1).
- ``path``: violation of path constraints (over their ``ref``) and of state bounds (over the
  state scale) between the nodes, where they are not enforced.
- ``control``: the change of each control across the interval (piecewise linear) or at its
  ends (piecewise constant), over the control scale, times the interval's fraction of the
  phase: the area between a switching control and its piecewise approximation. It
  localises switches of bang-bang controls, which the residual cannot see (for a constant
  control the polynomial of a double integrator satisfies the ODE exactly), and it shrinks
  as the intervals around a switch shrink (like h) and on smooth arcs like h^2.

Intervals over tolerance are split into equal parts, and the OCP is rebuilt and re-solved
warm-started from the previous solution, until all measures pass or ``max_iter``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcopt.errors import InputError
from fcopt.ocp.guess import GuessLike
from fcopt.ocp.model import OCP
from fcopt.ocp.solution import Solution
from fcopt.ocp.transcription import Transcription


@dataclass(frozen=True, eq=False)
class MeshError:
    """Per-interval error measures of one phase (see the module docstring)."""

    phase: str
    defect: np.ndarray
    path: np.ndarray
    control: np.ndarray

    @property
    def max_defect(self) -> float:
        """Largest defect measure."""
        return float(self.defect.max()) if self.defect.size else 0.0

    @property
    def max_path(self) -> float:
        """Largest path/bound violation between nodes."""
        return float(self.path.max()) if self.path.size else 0.0

    @property
    def max_control(self) -> float:
        """Largest control change measure."""
        return float(self.control.max()) if self.control.size else 0.0


@dataclass(frozen=True)
class RefinementStep:
    """One solve of the refinement loop."""

    iteration: int
    intervals: tuple[int, ...]
    max_defect: float
    max_path: float
    max_control: float
    objective: float
    success: bool
    status: str
    nlp_iterations: int
    build_time: float
    solve_time: float


@dataclass(frozen=True, eq=False)
class RefinementResult:
    """Outcome of :func:`refine`: last solution, its OCP and errors, and the history."""

    solution: Solution
    ocp: OCP
    transcription: Transcription
    errors: tuple[MeshError, ...]
    history: tuple[RefinementStep, ...]
    converged: bool


def _parameter_values(problem: Transcription, sol: Solution) -> np.ndarray:
    return np.array([sol.parameters[p.name] for p in problem.ocp.parameters], dtype=float)


def mesh_errors(transcription: Transcription, solution: Solution) -> tuple[MeshError, ...]:
    """Error measures of ``solution`` (a solution of ``transcription``) per phase and interval."""
    problem = transcription
    taus = problem.collocation.test_points()
    pvals = _parameter_values(problem, solution)
    out = []
    for li, (g, ph) in enumerate(zip(problem.grid.phases, solution.phases, strict=True)):
        N = ph.n_intervals
        if N != g.n_intervals:
            raise InputError("solution does not belong to this problem (mesh differs)")
        h = np.diff(ph.mesh_time)
        t = (ph.mesh_time[:-1, None] + h[:, None] * taus[None, :]).ravel()
        n = t.size
        x = ph.state(t)
        xdot = ph.state_derivative(t)
        u = ph.control(t) if problem.n_u else np.zeros((n, 0))
        fm = problem.dynamics(li).map(n)
        f = np.asarray(fm(x.T, u.T, pvals, t[None, :])).T
        r = np.abs(xdot - f) / problem.state_defect_scale[None, :]
        defect = h * r.reshape(N, taus.size, -1).max(axis=(1, 2))
        viol = np.zeros((N, taus.size))
        path = problem.path_constraints(li)
        if path is not None:
            gv = np.asarray(path.fn.map(n)(x.T, u.T, pvals, t[None, :])).T
            v = np.maximum(np.maximum(path.lower - gv, gv - path.upper), 0.0) / path.ref
            viol = np.maximum(viol, v.max(axis=1).reshape(N, -1))
        lo, hi = problem.state_bounds(li)
        vb = np.maximum(np.maximum(lo - x, x - hi), 0.0) / np.abs(problem.state_scale)
        viol = np.maximum(viol, vb.max(axis=1).reshape(N, -1))
        path = viol.max(axis=1)
        control = _control_measure(problem, ph)
        out.append(MeshError(ph.name, defect, path, control))
    return tuple(out)


def _control_measure(problem: Transcription, ph: Any) -> np.ndarray:
    N = ph.n_intervals
    if problem.n_u == 0:
        return np.zeros(N)
    U = ph.controls / np.abs(problem.control_scale)[None, :]
    frac = ph.fractions
    if ph.control_form == "linear":
        return np.abs(np.diff(U, axis=0)).max(axis=1) * frac
    m = np.zeros(N)
    if N > 1:
        jumps = np.abs(np.diff(U, axis=0)).max(axis=1)
        m[1:] = np.maximum(m[1:], jumps)
        m[:-1] = np.maximum(m[:-1], jumps)
    return m * frac


def split_mesh(
    fractions: np.ndarray, err: MeshError, *, tol: float, path_tol: float | None,
    control_tol: float | None, degree: int, max_split: int,
) -> np.ndarray:
    """New interval fractions: intervals over tolerance split into equal parts."""
    parts = []
    for k, f in enumerate(fractions):
        n = 1
        e = err.defect[k]
        if e > tol:
            n = max(n, min(max_split, max(2, math.ceil((e / tol) ** (1.0 / (degree + 1))))))
        if path_tol is not None and err.path[k] > path_tol:
            n = max(n, 2)
        if control_tol is not None and err.control[k] > control_tol:
            n = max(n, 2)
        parts.extend([f / n] * n)
    return np.asarray(parts)


def refine(
    ocp: OCP,
    *,
    tol: float = 1e-6,
    path_tol: float | None = None,
    control_tol: float | None = None,
    max_iter: int = 6,
    max_split: int = 4,
    max_intervals: int = 2000,
    build_options: Mapping[str, Any] | None = None,
    params: Mapping[str, float] | None = None,
    x0: Any = None,
    guess: GuessLike = None,
    on_step: Callable[[RefinementStep], Any] | None = None,
) -> RefinementResult:
    """Solve, estimate errors, split intervals, re-solve warm-started, until accurate.

    Parameters
    ----------
    ocp
        The problem on its starting meshes.
    tol
        Tolerance on the defect measure (state-scale units).
    path_tol, control_tol
        Tolerances on the between-node path violation and on the control change per
        interval; None switches a criterion off.
    max_iter
        Largest number of solves.
    max_split
        Largest number of parts one interval is split into per iteration.
    max_intervals
        Stop (not converged) rather than exceed this many intervals in a phase.
    build_options
        Keyword arguments of :class:`Problem`.
    params, x0, guess
        As for :meth:`Problem.solve`; ``guess`` is used for the first solve only.
    on_step
        Called with each :class:`RefinementStep`.
    """
    for name, v in (("tol", tol), ("path_tol", path_tol), ("control_tol", control_tol)):
        if v is not None and not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
            raise InputError(f"{name} must be a positive number, got {v!r}")
    if not isinstance(max_iter, int) or max_iter < 1:
        raise InputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
    if not isinstance(max_split, int) or max_split < 2:
        raise InputError(f"max_split must be an integer >= 2, got {max_split!r}")
    opts = dict(build_options or {})
    history: list[RefinementStep] = []
    current = ocp
    start = guess
    converged = False
    for it in range(max_iter):
        problem = current.build(**opts)
        sol = problem.solve(params=params, x0=x0, guess=start)
        errs = mesh_errors(problem, sol)
        step = RefinementStep(
            iteration=it,
            intervals=tuple(p.n_intervals for p in current.phases),
            max_defect=max(e.max_defect for e in errs),
            max_path=max(e.max_path for e in errs),
            max_control=max(e.max_control for e in errs),
            objective=sol.objective,
            success=sol.success,
            status=sol.stats.status,
            nlp_iterations=sol.stats.iterations,
            build_time=problem.build_time,
            solve_time=sol.stats.solve_time,
        )
        history.append(step)
        if on_step is not None:
            on_step(step)
        if not sol.success:
            break
        ok = step.max_defect <= tol
        ok &= path_tol is None or step.max_path <= path_tol
        ok &= control_tol is None or step.max_control <= control_tol
        if ok:
            converged = True
            break
        if it == max_iter - 1:
            break
        meshes = [
            split_mesh(ph.mesh, e, tol=tol, path_tol=path_tol, control_tol=control_tol,
                       degree=current.degree, max_split=max_split)
            for ph, e in zip(current.phases, errs)
        ]
        if any(m.size > max_intervals for m in meshes):
            break
        current = current.with_meshes(meshes)
        start = sol
    return RefinementResult(sol, current, problem, errs, tuple(history), converged)


__all__ = ["MeshError", "RefinementResult", "RefinementStep", "mesh_errors", "refine", "split_mesh"]
