"""Solutions: node values per phase, dense interpolation, labelled constraint reports."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcopt.errors import InfeasibleError, InputError, SolverError
from fcopt.ocp.collocation import Collocation
from fcopt.ocp.solver import SolverStats


@dataclass(frozen=True)
class ConstraintLabel:
    """Where a constraint row comes from.

    ``interval`` and ``node`` are -1 where they do not apply (e.g. a boundary constraint);
    ``node`` counts the interval's nodes, 0 being the interval start.
    """

    phase: str
    name: str
    interval: int
    node: int
    component: str

    def __str__(self) -> str:
        where = []
        if self.interval >= 0:
            where.append(f"interval {self.interval}")
        if self.node >= 0:
            where.append(f"node {self.node}")
        loc = f" ({', '.join(where)})" if where else ""
        comp = f"[{self.component}]" if self.component else ""
        return f"{self.phase}: {self.name}{comp}{loc}"


@dataclass(frozen=True, eq=False)
class ConstraintTable:
    """Labels, bounds and scale of every NLP constraint row (row order of ``g``).

    ``scale`` converts a scaled row value into the constraint's own units. The same table
    labels the NLP variables (``Transcription.variables``): there ``name`` is the kind ("state",
    "control", "duration", "parameter") and ``component`` the variable's name.
    """

    phase: np.ndarray
    name: np.ndarray
    interval: np.ndarray
    node: np.ndarray
    component: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray

    def __len__(self) -> int:
        return int(self.lower.size)

    def label(self, row: int) -> ConstraintLabel:
        """The label of one row."""
        return ConstraintLabel(
            str(self.phase[row]), str(self.name[row]), int(self.interval[row]),
            int(self.node[row]), str(self.component[row]),
        )

    def violation(self, g: np.ndarray) -> np.ndarray:
        """Scaled violation of each row at the row values ``g`` (0 where within its bounds)."""
        return np.maximum(np.maximum(self.lower - g, g - self.upper), 0.0)

    def max_violation(self, g: np.ndarray) -> float:
        """Largest scaled violation at ``g`` (0 for no rows)."""
        return float(np.max(self.violation(g), initial=0.0))

    def rows(self, name: str, phase: str | None = None) -> np.ndarray:
        """Row indices of constraint ``name`` (in ``phase`` if given)."""
        sel = self.name == name
        if phase is not None:
            sel &= self.phase == phase
        return np.flatnonzero(sel)


@dataclass(frozen=True)
class ConstraintRow:
    """A constraint row at the solution: scaled value, bounds, violation and multiplier."""

    label: ConstraintLabel
    value: float
    lower: float
    upper: float
    violation: float
    multiplier: float
    scale: float

    @property
    def value_unscaled(self) -> float:
        """The row value in the constraint's own units."""
        return self.value * self.scale

    def __str__(self) -> str:
        return (
            f"{self.label}: value {self.value:.4g} in [{self.lower:.4g}, {self.upper:.4g}], "
            f"violation {self.violation:.3g}, multiplier {self.multiplier:.3g}"
        )


@dataclass(frozen=True, eq=False)
class PhaseSolution:
    """Values of one phase at its nodes, with dense interpolation.

    Attributes
    ----------
    name, t0, duration
        Phase name, start time and duration (s).
    fractions
        (N,) interval fractions of the phase.
    mesh_time
        (N + 1,) absolute times of the interval boundaries.
    node_time
        (n_nodes,) absolute times of the state nodes.
    states
        (n_nodes, n_x) state values at the nodes.
    control_time, controls
        Control values: at mesh points (N + 1, linear form) or per interval (N, constant
        form, ``control_time`` = interval starts).
    """

    name: str
    t0: float
    duration: float
    fractions: np.ndarray
    mesh_time: np.ndarray
    node_time: np.ndarray
    states: np.ndarray
    control_time: np.ndarray
    controls: np.ndarray
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    control_form: str
    collocation: Collocation

    @property
    def n_intervals(self) -> int:
        """Number of mesh intervals."""
        return int(self.fractions.size)

    @property
    def t_end(self) -> float:
        """End time of the phase."""
        return self.t0 + self.duration

    def sample_times(self, per_interval: int) -> np.ndarray:
        """``per_interval`` times inside every mesh interval, at the midpoints of equal sub-steps
        (none on a mesh point): where a polynomial's excursions between the nodes show."""
        tau = (np.arange(per_interval) + 0.5) / per_interval
        return (self.mesh_time[:-1, None] + tau[None, :] * np.diff(self.mesh_time)[:, None]).ravel()

    def _node_block(self) -> np.ndarray:
        """(N, d + 1, n_x) polynomial node values per interval."""
        d = self.collocation.degree
        step = d if self.collocation.end_is_node else d + 1
        idx = np.arange(self.n_intervals)[:, None] * step + np.arange(d + 1)[None, :]
        return self.states[idx]

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = np.searchsorted(self.mesh_time, t, side="right") - 1
        k = np.clip(k, 0, self.n_intervals - 1)
        h = self.mesh_time[k + 1] - self.mesh_time[k]
        tau = np.where(h > 0, (t - self.mesh_time[k]) / np.where(h > 0, h, 1.0), 0.0)
        return k, tau, h

    def state(self, t: float | Sequence[float] | np.ndarray, name: str | None = None) -> np.ndarray:
        """States at times ``t`` through the collocation polynomials.

        Returns (len(t), n_x), or (n_x,) for scalar ``t``; one column if ``name`` is given.
        Times outside the phase extrapolate its first/last polynomial.
        """
        arr = np.asarray(t, dtype=float)
        ts = np.atleast_1d(arr).ravel()
        k, tau, _ = self._locate(ts)
        basis = self.collocation.basis(tau)  # (n, d+1)
        blocks = self._node_block()[k]  # (n, d+1, nx)
        out = np.einsum("nj,njx->nx", basis, blocks)
        if name is not None:
            out = out[:, self.state_names.index(_known(name, self.state_names, "state"))]
        return out[0] if arr.ndim == 0 else out

    def state_derivative(self, t: float | Sequence[float] | np.ndarray) -> np.ndarray:
        """d/dt of the collocation polynomials at ``t``: (len(t), n_x)."""
        ts = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        k, tau, h = self._locate(ts)
        dbasis = self.collocation.basis_derivative(tau)
        blocks = self._node_block()[k]
        return np.einsum("nj,njx->nx", dbasis, blocks) / h[:, None]

    def control(self, t: float | Sequence[float] | np.ndarray, name: str | None = None) -> np.ndarray:
        """Controls at ``t`` per their piecewise form: (len(t), n_u) or (n_u,) for scalar t."""
        arr = np.asarray(t, dtype=float)
        ts = np.atleast_1d(arr).ravel()
        nu = len(self.control_names)
        if nu == 0:
            out = np.zeros((ts.size, 0))
        elif self.control_form == "linear":
            out = np.column_stack([np.interp(ts, self.mesh_time, self.controls[:, j]) for j in range(nu)])
        else:
            k, _, _ = self._locate(ts)
            out = self.controls[k]
        if name is not None:
            out = out[:, self.control_names.index(_known(name, self.control_names, "control"))]
        return out[0] if arr.ndim == 0 else out


def _known(name: str, names: Sequence[str], what: str) -> str:
    if name not in names:
        raise InputError(f"unknown {what} {name!r}; known: {list(names)}")
    return name


@dataclass(frozen=True, eq=False)
class Solution:
    """Result of :meth:`Transcription.solve`.

    Attributes
    ----------
    phases
        One :class:`PhaseSolution` per phase.
    parameters
        All parameter values by name (static: optimised; runtime: as given).
    objective
        The objective ``J`` = Mayer + Lagrange terms, unscaled, with its own sign (also
        when :attr:`OCP.maximize <fcopt.ocp.model.OCP.maximize>` is set).
    stats
        :class:`SolverStats` (status, success, iterations, times).
    x, lam_x, g, lam_g
        Raw NLP vectors (scaled), kept for warm starts and reports.
    constraints
        :class:`ConstraintTable` labelling the rows of ``g``.
    variables
        :class:`ConstraintTable` labelling the entries of ``x``.
    p
        The NLP parameter vector (runtime values) of this solve.
    lam_p
        Multipliers of the NLP parameters as CasADi returns them: minus the derivative of the
        scaled NLP's Lagrangian with respect to ``p`` at the solution, so that
        ``dJ*/dp = -objective_scale x lam_p`` (the envelope theorem; see
        :mod:`fcopt.ocp.sensitivity`). None when not computed.
    """

    phases: tuple[PhaseSolution, ...]
    parameters: Mapping[str, float]
    objective: float
    stats: SolverStats
    x: np.ndarray
    lam_x: np.ndarray
    g: np.ndarray
    lam_g: np.ndarray
    constraints: ConstraintTable
    variables: ConstraintTable
    p: np.ndarray
    lam_p: np.ndarray | None = None

    @property
    def success(self) -> bool:
        """IPOPT reported convergence."""
        return self.stats.success

    @property
    def durations(self) -> tuple[float, ...]:
        """Phase durations (s)."""
        return tuple(ph.duration for ph in self.phases)

    @property
    def t_final(self) -> float:
        """End time of the last phase."""
        return self.phases[-1].t_end

    def phase(self, phase: int | str) -> PhaseSolution:
        """A phase by index or name."""
        if isinstance(phase, str):
            for ph in self.phases:
                if ph.name == phase:
                    return ph
            raise InputError(f"unknown phase {phase!r}")
        if isinstance(phase, (int, np.integer)) and 0 <= phase < len(self.phases):
            return self.phases[int(phase)]
        raise InputError(f"phase must be a name or an index < {len(self.phases)}, got {phase!r}")

    def state(self, phase: int | str, t: Any, name: str | None = None) -> np.ndarray:
        """States of ``phase`` at times ``t`` (see :meth:`PhaseSolution.state`)."""
        return self.phase(phase).state(t, name)

    def control(self, phase: int | str, t: Any, name: str | None = None) -> np.ndarray:
        """Controls of ``phase`` at times ``t``."""
        return self.phase(phase).control(t, name)

    def phase_at(self, t: float) -> int:
        """Index of the phase containing time ``t`` (the earlier at a boundary)."""
        for i, ph in enumerate(self.phases):
            if t <= ph.t_end:
                return i
        return len(self.phases) - 1

    def value(self, t: float | Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(states, controls) at global times ``t``, each phase through its own polynomials."""
        arr = np.asarray(t, dtype=float)
        ts = np.atleast_1d(arr).ravel()
        ends = np.array([ph.t_end for ph in self.phases])
        which = np.clip(np.searchsorted(ends, ts, side="left"), 0, len(self.phases) - 1)
        nx = len(self.phases[0].state_names)
        nu = len(self.phases[0].control_names)
        xs = np.empty((ts.size, nx))
        us = np.empty((ts.size, nu))
        for i, ph in enumerate(self.phases):
            sel = which == i
            if np.any(sel):
                xs[sel] = ph.state(ts[sel])
                us[sel] = ph.control(ts[sel])
        if arr.ndim == 0:
            return xs[0], us[0]
        return xs, us

    def _violation(self) -> np.ndarray:
        return self.constraints.violation(self.g)

    def _row(self, i: int, viol: np.ndarray) -> ConstraintRow:
        c = self.constraints
        return ConstraintRow(
            c.label(i), float(self.g[i]), float(c.lower[i]), float(c.upper[i]),
            float(viol[i]), float(self.lam_g[i]), float(c.scale[i]),
        )

    @property
    def max_violation(self) -> float:
        """Largest scaled constraint violation."""
        v = self._violation()
        return float(v.max()) if v.size else 0.0

    def violations(self, n: int = 10, tol: float = 0.0) -> list[ConstraintRow]:
        """The ``n`` most violated constraint rows (scaled violation > ``tol``), worst first."""
        v = self._violation()
        order = np.argsort(-v, kind="stable")
        return [self._row(int(i), v) for i in order[:n] if v[i] > tol]

    def active(self, tol: float = 1e-6, n: int | None = None) -> list[ConstraintRow]:
        """Inequality rows at a bound (within ``tol``, scaled), largest |multiplier| first."""
        c = self.constraints
        ineq = c.lower < c.upper
        at = ineq & ((np.abs(self.g - c.lower) <= tol) | (np.abs(self.g - c.upper) <= tol))
        idx = np.flatnonzero(at)
        idx = idx[np.argsort(-np.abs(self.lam_g[idx]), kind="stable")]
        if n is not None:
            idx = idx[:n]
        v = self._violation()
        return [self._row(int(i), v) for i in idx]

    def active_bounds(self, tol: float = 1e-6, n: int | None = None) -> list[ConstraintRow]:
        """Variables at a (non-fixed) bound within ``tol`` (scaled), largest |multiplier| first.

        ``label.name`` is the kind ("state", "control", "duration", "parameter") and
        ``label.component`` the variable.
        """
        v = self.variables
        free = v.lower < v.upper
        at = free & ((np.abs(self.x - v.lower) <= tol) | (np.abs(self.x - v.upper) <= tol))
        idx = np.flatnonzero(at)
        idx = idx[np.argsort(-np.abs(self.lam_x[idx]), kind="stable")]
        if n is not None:
            idx = idx[:n]
        return [
            ConstraintRow(v.label(int(i)), float(self.x[i]), float(v.lower[i]), float(v.upper[i]),
                          0.0, float(self.lam_x[i]), float(v.scale[i]))
            for i in idx
        ]

    def report(self, n: int = 5) -> str:
        """A short text report: status, objective, durations, worst violations."""
        s = self.stats
        lines = [
            f"status {s.status} ({'success' if s.success else 'FAILED'}), {s.iterations} iterations, "
            f"objective {self.objective:.8g}",
            "durations " + ", ".join(f"{ph.name}={ph.duration:.6g}" for ph in self.phases),
            f"build {s.build_time:.2f} s, solve {s.solve_time:.2f} s "
            f"({s.time_per_iteration * 1e3:.1f} ms/iteration)",
        ]
        worst = self.violations(n, tol=1e-8)
        if worst:
            lines.append("most violated constraints (scaled):")
            lines.extend(f"  {r}" for r in worst)
        return "\n".join(lines)

    def require_success(self) -> Solution:
        """Return self if IPOPT converged; else raise InfeasibleError or SolverError."""
        if self.stats.success:
            return self
        worst = self.violations(1)
        where = f"; worst: {worst[0]}" if worst else ""
        if self.stats.infeasible:
            raise InfeasibleError(f"NLP infeasible ({self.stats.status}){where}")
        raise SolverError(f"NLP not solved ({self.stats.status}){where}")
