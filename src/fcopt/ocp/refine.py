"""Error-driven mesh refinement.

Three measures per interval, evaluated at the midpoints between collocation nodes
(:meth:`Collocation.test_points`) through the collocation polynomials; each is a state
error in units of the states' defect scales, so none depends on the length of the horizon:

- ``defect``: the dynamics residual ``|d/dt x_poly - f(x_poly, u, p, t)|`` times the interval
  length ``h``: the state error the interval would accumulate. It scales as h^(d+1).
- ``path``: violation of path constraints (over their ``ref``) and of state bounds (over the
  state scale) between the nodes, where they are not enforced.
- ``control``: ``h |f(x, u_other, p, t) - f(x, u, p, t)|``, where ``u_other`` are the
  neighbouring interval values (piecewise-constant controls) or the interval's end values
  (piecewise-linear ones): the state error the control step would make over the interval.
  It localises switches of bang-bang controls, which the residual cannot see (for a
  constant control the polynomial of a double integrator satisfies the ODE exactly), and
  it shrinks as the intervals around a switch shrink (like h) and on smooth arcs like h^2.

Intervals over tolerance are split into equal parts, and the OCP is rebuilt and re-solved
warm-started from the previous solution. When all measures pass, the objective is checked
on the mesh with every interval halved: refinement has converged when the error of the
objective estimated from the two solves is below ``objective_tol`` (relative). A local
split changes the objective only where it splits, so only a uniform halving estimates the
error of the whole mesh. When the check
fails, the measures' tolerances are tightened four-fold and refinement goes on from the
checked mesh's error measures.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcopt.errors import InputError
from fcopt.ocp.guess import GuessLike
from fcopt.ocp.model import OCP, normalise_mesh
from fcopt.ocp.solution import PhaseSolution, Solution
from fcopt.ocp.transcription import Transcription

#: Outcomes of :func:`refine`.
REFINEMENT_STATUSES = ("converged", "chattering", "max_iter", "max_intervals", "solver_failed")

#: Tolerances shrink by this factor when the mesh measures pass but the objective still moves.
TIGHTEN = 4.0

#: Convergence order of the objective assumed by the objective check: halving every interval
#: of a mesh with error ``e`` leaves ``e / 2^p``, so the mesh's own error is estimated as
#: ``|J_halved - J| / (1 - 2^-p)``. Piecewise-constant controls give p = 2 (the lowest order
#: here), so the estimate is safe for every form.
OBJECTIVE_ORDER = 2

#: A control step smaller than this fraction of the control's range over the phase is taken
#: for solver noise (IPOPT leaves ~1e-4 noise where the objective is flat in the control).
OSCILLATION_FLOOR = 1e-3

#: Chattering: oscillating intervals in this many consecutive solves ...
CHATTER_STEPS = 3
#: ... at least this many each time ...
CHATTER_MIN_INTERVALS = 3
#: ... while the largest control measure falls by less than this factor over those solves.
CHATTER_DECAY = 0.5


@dataclass(frozen=True, eq=False)
class MeshError:
    """Per-interval error measures of one phase (see the module docstring).

    ``oscillating`` marks the intervals where some control is a strict local extremum
    between its neighbours (both steps above :data:`OSCILLATION_FLOOR` of its range).
    """

    phase: str
    defect: np.ndarray
    path: np.ndarray
    control: np.ndarray
    oscillating: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.oscillating is None:
            object.__setattr__(self, "oscillating", np.zeros(self.defect.shape, dtype=bool))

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
        """Largest control measure."""
        return float(self.control.max()) if self.control.size else 0.0


@dataclass(frozen=True)
class RefinementStep:
    """One solve of the refinement loop.

    ``check`` marks the objective check on a uniformly halved mesh (see
    :func:`refine`); ``objective_change`` is ``|J - J_ref| / max(|J|, |objective_ref|)``,
    ``J_ref`` being the previous solve's objective (the checked mesh's for a check; NaN for
    the first solve); ``oscillating`` counts the intervals over ``control_tol`` whose
    control oscillates between neighbours; ``tolerance_factor`` is the factor the
    tolerances had been tightened by when this solve's measures were judged.
    """

    iteration: int
    intervals: tuple[int, ...]
    max_defect: float
    max_path: float
    max_control: float
    objective: float
    objective_change: float
    oscillating: int
    tolerance_factor: float
    check: bool
    success: bool
    status: str
    nlp_iterations: int
    build_time: float
    solve_time: float


@dataclass(frozen=True, eq=False)
class RefinementResult:
    """Outcome of :func:`refine`.

    ``solution``, ``ocp``, ``transcription`` and ``errors`` belong to the last refined mesh
    (for "converged": the mesh that passed its measures and its objective check).
    ``history`` has one step per refined mesh, ``checks`` one per objective check (the
    solves on uniformly halved meshes). ``status`` is one of :data:`REFINEMENT_STATUSES`:
    "converged" (all measures within their tolerances and the objective settled),
    "chattering" (a control oscillates between neighbouring intervals and refining does
    not reduce it), "max_iter", "max_intervals", or "solver_failed" (an NLP solve did not
    succeed).
    """

    solution: Solution
    ocp: OCP
    transcription: Transcription
    errors: tuple[MeshError, ...]
    history: tuple[RefinementStep, ...]
    checks: tuple[RefinementStep, ...]
    status: str

    @property
    def converged(self) -> bool:
        """True when refinement reached its tolerances."""
        return self.status == "converged"


def _parameter_values(tr: Transcription, sol: Solution) -> np.ndarray:
    return np.array([sol.parameters[p.name] for p in tr.ocp.parameters], dtype=float)


def mesh_errors(transcription: Transcription, solution: Solution) -> tuple[MeshError, ...]:
    """Error measures of ``solution`` (a solution of ``transcription``) per phase and interval."""
    tr = transcription
    taus = tr.collocation.test_points()
    pvals = _parameter_values(tr, solution)
    out = []
    for li, (g, ph) in enumerate(zip(tr.grid.phases, solution.phases, strict=True)):
        N = ph.n_intervals
        if N != g.n_intervals:
            raise InputError("solution does not belong to this transcription (mesh differs)")
        h = np.diff(ph.mesh_time)
        t = (ph.mesh_time[:-1, None] + h[:, None] * taus[None, :]).ravel()
        n = t.size
        x = ph.state(t)
        xdot = ph.state_derivative(t)
        u = ph.control(t) if tr.n_u else np.zeros((n, 0))
        fm = tr.dynamics(li).map(n)
        f = np.asarray(fm(x.T, u.T, pvals, t[None, :])).T
        r = np.abs(xdot - f) / tr.state_defect_scale[None, :]
        defect = h * r.reshape(N, taus.size, -1).max(axis=(1, 2))
        viol = np.zeros((N, taus.size))
        path = tr.path_constraints(li)
        if path is not None:
            gv = np.asarray(path.fn.map(n)(x.T, u.T, pvals, t[None, :])).T
            v = np.maximum(np.maximum(path.lower - gv, gv - path.upper), 0.0) / path.ref
            viol = np.maximum(viol, v.max(axis=1).reshape(N, -1))
        lo, hi = tr.state_bounds(li)
        vb = np.maximum(np.maximum(lo - x, x - hi), 0.0) / np.abs(tr.state_scale)
        viol = np.maximum(viol, vb.max(axis=1).reshape(N, -1))
        control = np.zeros(N)
        if tr.n_u:
            k = np.repeat(np.arange(N), taus.size)
            for other in _other_controls(ph, k):
                fo = np.asarray(fm(x.T, other.T, pvals, t[None, :])).T
                e = np.abs(fo - f) / tr.state_defect_scale[None, :]
                control = np.maximum(control, h * e.reshape(N, taus.size, -1).max(axis=(1, 2)))
        out.append(MeshError(ph.name, defect, viol.max(axis=1), control, _oscillating(ph)))
    return tuple(out)


def _other_controls(ph: PhaseSolution, k: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per test point of interval ``k``: the control values its own is compared with."""
    U, N = ph.controls, ph.n_intervals
    if ph.control_form == "linear":
        return U[k], U[k + 1]
    return U[np.maximum(k - 1, 0)], U[np.minimum(k + 1, N - 1)]


def _oscillating(ph: PhaseSolution) -> np.ndarray:
    """Intervals where a control is a strict local extremum between its neighbours.

    Constant controls: interval values; linear ones: an interval whose start or end value
    is such an extremum of the mesh-point values.
    """
    U = ph.controls
    out = np.zeros(ph.n_intervals, dtype=bool)
    if U.shape[1] == 0 or U.shape[0] < 3:
        return out
    du = np.diff(U, axis=0)
    floor = OSCILLATION_FLOOR * np.maximum(np.ptp(U, axis=0), np.finfo(float).tiny)
    big = np.abs(du) > floor[None, :]
    ext = ((du[:-1] * du[1:]) < 0) & big[:-1] & big[1:]  # at value index 1 .. n - 2
    at = np.flatnonzero(ext.any(axis=1)) + 1
    if ph.control_form == "linear":
        out[np.minimum(at, ph.n_intervals - 1)] = True
        out[at - 1] = True
    else:
        out[at] = True
    return out


def split_intervals(fractions: Sequence[float], parts: Sequence[int]) -> np.ndarray:
    """Interval fractions with interval ``k`` split into ``parts[k]`` equal parts."""
    frac = np.asarray(fractions, dtype=float)
    n = np.asarray(parts, dtype=int)
    if n.shape != frac.shape or np.any(n < 1):
        raise InputError(f"parts must be {frac.size} integers >= 1")
    return np.repeat(frac / n, n)


def split_worst_intervals(transcription: Transcription, solution: Solution, share: float = 0.25) -> list[np.ndarray]:
    """Each phase's interval fractions with its worst ``share`` of intervals (at least one) halved.

    "Worst" by the larger of the defect and the path measure of :func:`mesh_errors`: a quick
    local refinement where a caller's own check (e.g. a verification by simulation) failed,
    without the tolerances of :func:`refine`.
    """
    meshes = []
    for phase, err in zip(transcription.ocp.phases, mesh_errors(transcription, solution), strict=True):
        measure = np.maximum(err.defect, err.path)
        worst = np.argsort(measure)[-max(1, int(share * measure.size)):]
        parts = np.ones(measure.size, dtype=int)
        parts[worst] = 2
        meshes.append(split_intervals(normalise_mesh(phase.mesh), parts))
    return meshes


def split_mesh(
    fractions: np.ndarray, err: MeshError, *, tol: float, path_tol: float | None,
    control_tol: float | None, degree: int, max_split: int,
) -> np.ndarray:
    """New interval fractions: intervals over tolerance split into equal parts.

    A defect ``e`` over ``tol`` splits into ``ceil((e / tol)^(1 / (d + 1)))`` parts (its
    convergence order, at least 2, at most ``max_split``); a path or control measure over
    its tolerance halves the interval.
    """
    parts = np.ones(len(fractions), dtype=int)
    over = err.defect > tol
    if np.any(over):
        need = np.ceil((err.defect[over] / tol) ** (1.0 / (degree + 1)))
        parts[over] = np.clip(need, 2, max_split).astype(int)
    for measure, t in ((err.path, path_tol), (err.control, control_tol)):
        if t is not None:
            parts[measure > t] = np.maximum(parts[measure > t], 2)
    return split_intervals(fractions, parts)


def _within(err: MeshError, tol: float, path_tol: float | None, control_tol: float | None) -> bool:
    return (err.max_defect <= tol and (path_tol is None or err.max_path <= path_tol)
            and (control_tol is None or err.max_control <= control_tol))


def _scaled(factor: float, *tols: float | None) -> tuple[float | None, ...]:
    return tuple(None if v is None else v * factor for v in tols)


def _tightened(errs: Sequence[MeshError], factor: float, tol: float, path_tol: float | None,
               control_tol: float | None) -> float:
    """The factor after one tightening, and further until some interval is over tolerance
    (the worst one at least), so that the next mesh differs from this one."""
    worst = 0.0
    for e in errs:
        for measure, t in ((e.defect, tol), (e.path, path_tol), (e.control, control_tol)):
            if t is not None and measure.size:
                worst = max(worst, float(measure.max()) / t)
    factor /= TIGHTEN
    if 0.0 < worst <= factor:
        factor = 0.5 * worst  # the worst interval splits
    return factor


def _chattering(history: Sequence[RefinementStep]) -> bool:
    """A control oscillates in the intervals refinement keeps splitting, without its measure
    falling (a switch or a smooth arc halves it with every split)."""
    last = history[-CHATTER_STEPS:]
    if len(last) < CHATTER_STEPS:
        return False
    if any(s.oscillating < CHATTER_MIN_INTERVALS for s in last):
        return False
    return last[-1].max_control > CHATTER_DECAY * last[0].max_control


def refine(
    ocp: OCP,
    *,
    tol: float = 1e-6,
    path_tol: float | None = None,
    control_tol: float | None = None,
    objective_tol: float | None = 1e-6,
    max_iter: int = 10,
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
        Tolerance on the defect measure (state error in defect-scale units).
    path_tol, control_tol
        Tolerances on the between-node path violation and on the control measure (state
        error in defect-scale units); None switches a criterion off.
    objective_tol
        Once the measures pass, the objective is solved again on the mesh with every
        interval halved; the mesh converged when its objective error estimated from the
        two, ``|J_halved - J| / (1 - 2^-p)`` (:data:`OBJECTIVE_ORDER`), is at most
        ``objective_tol * max(|J|, |objective_ref|)``. Otherwise the measures' tolerances
        are tightened by :data:`TIGHTEN` and refinement continues. None accepts the first
        mesh whose measures pass, unchecked.
    max_iter
        Largest number of refined meshes (the objective checks come on top, at most one
        per mesh).
    max_split
        Largest number of parts one interval is split into per iteration.
    max_intervals
        Stop (status "max_intervals") rather than exceed this many intervals in a phase.
    build_options
        Keyword arguments of :class:`~fcopt.ocp.transcription.Transcription`.
    params, x0, guess
        As for :meth:`Transcription.solve`; ``guess`` is used for the first solve only.
    on_step
        Called with the :class:`RefinementStep` of each refined mesh (the objective checks
        are in :attr:`RefinementResult.checks`).

    Returns
    -------
    RefinementResult
        With ``status`` saying whether and why refinement stopped.
    """
    for name, v in (("tol", tol), ("path_tol", path_tol), ("control_tol", control_tol),
                    ("objective_tol", objective_tol)):
        if v is not None and not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
            raise InputError(f"{name} must be a positive number, got {v!r}")
    for name, v, least in (("max_iter", max_iter, 1), ("max_split", max_split, 2), ("max_intervals", max_intervals, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise InputError(f"{name} must be an integer >= {least}, got {v!r}")
    opts = dict(build_options or {})
    history: list[RefinementStep] = []
    checks: list[RefinementStep] = []
    current, start = ocp, guess
    factor = 1.0  # tolerance tightening after failed objective checks
    status = "max_iter"

    def record(into: list[RefinementStep], it: int, o: OCP, tr: Transcription, sol: Solution,
               errs: Sequence[MeshError], reference: float | None, check: bool) -> RefinementStep:
        ct = None if control_tol is None else control_tol * factor
        change = math.nan if reference is None else (
            abs(sol.objective - reference) / max(abs(sol.objective), abs(ocp.objective_ref)))
        step = RefinementStep(
            iteration=it, intervals=tuple(p.n_intervals for p in o.phases),
            max_defect=max(e.max_defect for e in errs), max_path=max(e.max_path for e in errs),
            max_control=max(e.max_control for e in errs), objective=sol.objective, objective_change=change,
            oscillating=0 if ct is None else int(sum(np.count_nonzero(e.oscillating & (e.control > ct))
                                                     for e in errs)),
            tolerance_factor=factor, check=check, success=sol.success, status=sol.stats.status,
            nlp_iterations=sol.stats.iterations, build_time=tr.build_time, solve_time=sol.stats.solve_time,
        )
        into.append(step)
        if on_step is not None and not check:
            on_step(step)
        return step

    previous: float | None = None
    for it in range(max_iter):
        tr = current.build(**opts)
        sol = tr.solve(params=params, x0=x0, guess=start)
        errs = mesh_errors(tr, sol)
        record(history, it, current, tr, sol, errs, previous, False)
        if not sol.success:
            status = "solver_failed"
            break
        start = sol
        if all(_within(e, *_scaled(factor, tol, path_tol, control_tol)) for e in errs):
            if objective_tol is None:
                status = "converged"
                break
            halved = current.with_meshes([split_intervals(ph.mesh, np.full(ph.n_intervals, 2))
                                          for ph in current.phases])
            if any(ph.n_intervals > max_intervals for ph in halved.phases):
                status = "max_intervals"  # the objective check would exceed the limit
                break
            tr_c = halved.build(**opts)
            sol_c = tr_c.solve(params=params, x0=x0, guess=sol)
            step = record(checks, it, halved, tr_c, sol_c, mesh_errors(tr_c, sol_c), sol.objective, True)
            if not sol_c.success:
                status = "solver_failed"
                break
            if step.objective_change / (1.0 - 2.0**-OBJECTIVE_ORDER) <= objective_tol:
                status = "converged"
                break
            factor = _tightened(errs, factor, tol, path_tol, control_tol)
            start = sol_c
        elif _chattering(history):
            status = "chattering"
            break
        if it == max_iter - 1:
            break
        t, pt, ct = _scaled(factor, tol, path_tol, control_tol)
        meshes = [split_mesh(ph.mesh, e, tol=t, path_tol=pt, control_tol=ct, degree=current.degree,
                             max_split=max_split)
                  for ph, e in zip(current.phases, errs, strict=True)]
        if any(m.size > max_intervals for m in meshes):
            status = "max_intervals"
            break
        previous = sol.objective
        current = current.with_meshes(meshes)
    return RefinementResult(sol, current, tr, errs, tuple(history), tuple(checks), status)


__all__ = ["REFINEMENT_STATUSES", "MeshError", "RefinementResult", "RefinementStep", "mesh_errors", "refine",
           "split_intervals", "split_mesh", "split_worst_intervals"]
