"""Constraint and variable rows: expressions with bounds, labels and scales.

Every row of the NLP (constraint or variable) carries a phase, a name, an interval, a node,
a component, bounds and a scale; :func:`broadcast` turns a scalar or a per-row value into
one entry per row, for all of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from fcopt.errors import InputError
from fcopt.ocp.grid import Grid, PhaseGrid, PhaseSymbols
from fcopt.ocp.model import OCP, BoundaryConstraint, Control, Parameter, Phase, State, Symbols, casadi_name
from fcopt.ocp.solution import ConstraintTable

_LABELS = (("phase", object), ("name", object), ("interval", int), ("node", int), ("component", object))


def broadcast(value: Any, n: int, what: str, dtype: Any = float) -> np.ndarray:
    """``value`` as ``n`` entries: a single value repeated, or exactly ``n`` values."""
    a = np.asarray(value, dtype=dtype).ravel()
    if a.size == 1:
        return np.full(n, a[0], dtype=dtype)
    if a.size != n:
        raise InputError(f"{what}: expected 1 or {n} values, got {a.size}")
    return a


def bound_pair(spec: Any, what: str) -> tuple[float, float]:
    """``(lower, upper)`` from a number (both) or a pair with ``None`` for no bound."""
    if isinstance(spec, tuple):
        if len(spec) != 2:
            raise InputError(f"{what}: bounds must be (lower, upper), got {spec!r}")
        lo = -math.inf if spec[0] is None else float(spec[0])
        hi = math.inf if spec[1] is None else float(spec[1])
    else:
        try:
            lo = hi = float(spec)
        except (TypeError, ValueError):
            raise InputError(f"{what}: expected a number or (lower, upper), got {spec!r}") from None
    if lo > hi:
        raise InputError(f"{what}: lower {lo} exceeds upper {hi}")
    return lo, hi


def scaled_bounds(lo: float, hi: float, var: State | Control | Parameter) -> tuple[float, float]:
    """Bounds of the NLP variable ``(v - ref0) / (ref - ref0)``."""
    a = (lo - var.ref0) / var.scale
    b = (hi - var.ref0) / var.scale
    return (a, b) if var.scale > 0 else (b, a)


def phase_bounds(decls: Sequence[State | Control], phase: Phase) -> tuple[np.ndarray, np.ndarray]:
    """Declared bounds of ``decls`` with the phase's overrides (unscaled)."""
    lo = np.array([v.lower for v in decls], dtype=float)
    hi = np.array([v.upper for v in decls], dtype=float)
    for j, v in enumerate(decls):
        if v.name in phase.bounds:
            lo[j], hi[j] = bound_pair(phase.bounds[v.name], f"phase {phase.name!r} bounds[{v.name!r}]")
    return lo, hi


class ConstraintRows:
    """Accumulates constraint expressions with bounds, labels and scales.

    ``sources`` marks the blocks that are mapped outputs of an interval function, as
    (phase index, output index); the structured derivatives replace those blocks.
    """

    def __init__(self) -> None:
        self.exprs: list[ca.MX] = []
        self.sources: list[tuple[int, int] | None] = []
        self.offsets: list[int] = []
        self.n = 0
        self._cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("phase", "name", "interval", "node", "component", "lower", "upper", "scale")
        }

    def add(
        self, expr: ca.MX, *, lower: Any, upper: Any, phase: str, name: Any,
        interval: Any = -1, node: Any = -1, component: Any = "", scale: Any = 1.0,
        source: tuple[int, int] | None = None,
    ) -> None:
        """Append the entries of ``expr`` as rows; labels and bounds are broadcast."""
        e = ca.vec(expr)
        n = e.numel()
        if n == 0:
            return
        what = f"constraint {name if isinstance(name, str) else name[0]!r}"
        values = dict(phase=phase, name=name, interval=interval, node=node, component=component)
        for key, dtype in _LABELS:
            self._cols[key].append(broadcast(values[key], n, f"{what} {key}", dtype))
        for key, v in (("lower", lower), ("upper", upper), ("scale", scale)):
            self._cols[key].append(broadcast(v, n, f"{what} {key}"))
        self.exprs.append(e)
        self.sources.append(source)
        self.offsets.append(self.n)
        self.n += n

    def table(self) -> tuple[ca.MX, ConstraintTable]:
        """The stacked constraint vector and its labels."""
        g = ca.vertcat(*self.exprs) if self.exprs else ca.MX(0, 1)
        return g, _table(self._cols, {})


def _table(cols: dict[str, list[np.ndarray]], extra: dict[str, np.ndarray]) -> ConstraintTable:
    dtypes = dict(_LABELS)
    cat = {
        k: np.concatenate(v) if v else np.zeros(0, dtype=dtypes.get(k, float)) for k, v in cols.items()
    }
    cat.update(extra)
    for k in ("interval", "node"):
        cat[k] = cat[k].astype(int)
    for v in cat.values():
        v.setflags(write=False)
    return ConstraintTable(**cat)


@dataclass(frozen=True, eq=False)
class PhaseVariableBounds:
    """Scaled bounds of one phase's variables: X (n_x x n_nodes), U (n_u x n_controls), T."""

    x_lower: np.ndarray
    x_upper: np.ndarray
    u_lower: np.ndarray
    u_upper: np.ndarray
    t_lower: np.ndarray
    t_upper: np.ndarray


def phase_variable_bounds(
    phase: Phase, grid: PhaseGrid, states: Sequence[State], controls: Sequence[Control]
) -> PhaseVariableBounds:
    """Declared bounds, the phase's overrides, and its initial/final values, scaled."""

    def scaled(decls: Sequence[State | Control]) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = phase_bounds(decls, phase)
        pairs = [scaled_bounds(a, b, v) for a, b, v in zip(lo, hi, decls, strict=True)]
        return np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])

    xlb, xub = scaled(states)
    ulb, uub = scaled(controls)
    x_lb = np.repeat(xlb[:, None], grid.n_nodes, axis=1)
    x_ub = np.repeat(xub[:, None], grid.n_nodes, axis=1)
    u_lb = np.repeat(ulb[:, None], grid.n_controls, axis=1)
    u_ub = np.repeat(uub[:, None], grid.n_controls, axis=1)
    state_index = {s.name: j for j, s in enumerate(states)}
    control_index = {c.name: j for j, c in enumerate(controls)}
    for where, col in (("initial", 0), ("final", -1)):
        for name, spec in getattr(phase, where).items():
            lo, hi = bound_pair(spec, f"phase {phase.name!r} {where}[{name!r}]")
            if name in state_index:
                j, decl, lb, ub = state_index[name], states[state_index[name]], x_lb, x_ub
            else:
                j, decl, lb, ub = control_index[name], controls[control_index[name]], u_lb, u_ub
            a, b = scaled_bounds(lo, hi, decl)
            lb[j, col] = max(lb[j, col], a)
            ub[j, col] = min(ub[j, col], b)
    for lb, ub, what in ((x_lb, x_ub, "state"), (u_lb, u_ub, "control")):
        if np.any(lb > ub):
            raise InputError(f"phase {phase.name!r}: {what} bounds cross after initial/final/bounds")
    dur = phase.duration
    t_lb = np.full(grid.n_durations, dur.lower / dur.ref)
    t_ub = np.full(grid.n_durations, dur.upper / dur.ref)
    return PhaseVariableBounds(x_lb, x_ub, u_lb, u_ub, t_lb, t_ub)


def variable_table(
    grid: Grid, phases: Sequence[Phase], states: Sequence[State], controls: Sequence[Control],
    static: Sequence[Parameter], lower: np.ndarray, upper: np.ndarray,
) -> ConstraintTable:
    """Labels of the NLP variables: ``name`` is the kind ("state", "control", "duration",
    "parameter"), ``component`` the variable's name."""
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("phase", "name", "interval", "node", "component", "scale")}

    def add(phase: str, kind: str, interval: Any, node: Any, comp: np.ndarray, scale: Any) -> None:
        n = comp.size
        values = dict(phase=phase, name=kind, interval=interval, node=node, component=comp)
        for key, dtype in _LABELS:
            cols[key].append(broadcast(values[key], n, f"variable {kind} {key}", dtype))
        cols["scale"].append(broadcast(scale, n, f"variable {kind} scale"))

    nx, nu = len(states), len(controls)
    snames = np.array([v.name for v in states], dtype=object)
    cnames = np.array([v.name for v in controls], dtype=object)
    x_scale = np.array([v.scale for v in states])
    u_scale = np.array([v.scale for v in controls])
    for g, ph in zip(grid.phases, phases, strict=True):
        r = np.arange(nx * g.n_nodes)
        node = r // nx
        k = g.node_interval[node]
        add(ph.name, "state", k, node - k * grid.step, snames[r % nx], x_scale[r % nx])
        if nu:
            r = np.arange(nu * g.n_controls)
            add(ph.name, "control", r // nu, 0, cnames[r % nu], u_scale[r % nu])
        if g.n_durations:
            nT = g.n_durations
            add(ph.name, "duration", np.arange(nT) if nT > 1 else -1, -1, np.array([""] * nT, dtype=object),
                ph.duration.ref)
    if static:
        add("*", "parameter", -1, -1, np.array([p.name for p in static], dtype=object),
            np.array([p.scale for p in static]))
    return _table(cols, {"lower": lower.copy(), "upper": upper.copy()})


def slew_rows(
    rows: ConstraintRows, phase: Phase, grid: PhaseGrid, symbols: PhaseSymbols, controls: Sequence[Control],
    *, linear: bool,
) -> None:
    """``|du/dt| <= rate`` rows of one phase: across each interval (linear controls) or
    between neighbouring interval values with the mean of their lengths (constant)."""
    N = grid.n_intervals
    ref = phase.duration.ref
    H = symbols.interval_durations * ca.DM(grid.fractions).T  # 1 x N, seconds
    for j, cd in enumerate(controls):
        if cd.rate is None:
            continue
        r = cd.rate
        du = cd.scale * (symbols.U[j, 1:] - symbols.U[j, :-1])
        if linear:
            h = H
            href = ref * grid.fractions
            ivals = np.arange(N)
        else:
            if N < 2:
                continue
            h = 0.5 * (H[:, :-1] + H[:, 1:])
            href = ref * 0.5 * (grid.fractions[:-1] + grid.fractions[1:])
            ivals = np.arange(1, N)
        # Linear in U and T: du - r h <= 0 and du + r h >= 0, in units of r * h_ref.
        sc = ca.DM(r * href).T
        rows.add((du - r * h) / sc, lower=-math.inf, upper=0.0, phase=phase.name,
                 name="slew_upper", interval=ivals, component=cd.name, scale=r * href)
        rows.add((du + r * h) / sc, lower=0.0, upper=math.inf, phase=phase.name,
                 name="slew_lower", interval=ivals, component=cd.name, scale=r * href)


def link_rows(
    rows: ConstraintRows, ocp: OCP, symbols: Sequence[PhaseSymbols], state_scale: np.ndarray,
    control_scale: np.ndarray,
) -> None:
    """Continuity of the linked states and controls from each phase to the next."""
    for i in range(1, len(ocp.phases)):
        ph, cur, prev = ocp.phases[i], symbols[i], symbols[i - 1]
        for kind, spec, names, mats, scales in (
            ("state", ph.link_states, [s.name for s in ocp.states], (cur.X, prev.X), state_scale),
            ("control", ph.link_controls, [c.name for c in ocp.controls], (cur.U, prev.U), control_scale),
        ):
            if spec is False or not names:
                continue
            sel = names if spec is True else list(spec)
            idx = [names.index(n) for n in sel]
            now, old = mats
            rows.add(now[idx, 0] - old[idx, -1], lower=0.0, upper=0.0, phase=ph.name,
                     name=f"link_{kind}", interval=0, node=0,
                     component=np.array(sel, dtype=object), scale=np.abs(scales)[idx])


def initial_state_rows(
    rows: ConstraintRows, ocp: OCP, symbols: Sequence[PhaseSymbols], slots: Sequence[tuple[int, list[int]]],
    values: ca.MX, start: int, state_ref0: np.ndarray, state_scale: np.ndarray,
) -> None:
    """Runtime initial states: ``X[idx, 0]`` of each slot's phase equals the next entries of
    ``values`` from ``start`` on (unscaled, in slot order)."""
    k = start
    for li, idx in slots:
        n = len(idx)
        target = (values[k:k + n] - ca.DM(state_ref0[idx])) / ca.DM(state_scale[idx])
        rows.add(symbols[li].X[idx, 0] - target, lower=0.0, upper=0.0, phase=ocp.phases[li].name,
                 name="initial_state", interval=0, node=0,
                 component=np.array([ocp.states[i].name for i in idx], dtype=object),
                 scale=np.abs(state_scale[idx]))
        k += n


def boundary_rows(rows: ConstraintRows, boundary: Sequence[BoundaryConstraint], sym: Symbols) -> None:
    """The boundary constraints, traced on ``sym`` and divided by their ``ref``."""
    for bc in boundary:
        try:
            val = ca.vec(ca.MX(bc.fn(sym)))
        except Exception as exc:  # a user callable may raise anything while tracing
            raise InputError(f"boundary constraint {bc.name!r} failed: {exc}") from exc
        n = val.numel()
        lo = broadcast(bc.lower, n, f"boundary {bc.name!r} lower")
        hi = broadcast(bc.upper, n, f"boundary {bc.name!r} upper")
        ref = broadcast(bc.ref, n, f"boundary {bc.name!r} ref")
        if np.any(ref <= 0) or np.any(lo > hi):
            raise InputError(f"boundary {bc.name!r}: needs ref > 0 and lower <= upper")
        rows.add(
            val / ca.DM(ref), lower=lo / ref, upper=hi / ref, phase="*", name=bc.name,
            component=[str(j) if n > 1 else "" for j in range(n)], scale=ref,
        )


@dataclass(frozen=True, eq=False)
class PathFunction:
    """The path constraints of one phase as one SX Function ``(x, u, p, t)``, stacked.

    ``lower``, ``upper`` and ``ref`` have one entry per output; ``names`` and
    ``components`` label the outputs.
    """

    fn: ca.Function
    lower: np.ndarray
    upper: np.ndarray
    ref: np.ndarray
    names: tuple[str, ...]
    components: tuple[str, ...]

    @property
    def size(self) -> int:
        """Number of outputs."""
        return int(self.lower.size)


def path_function(
    phase: Phase, trace: Callable[[Any, str, int | None], ca.Function], nx: int, nu: int, npar: int
) -> PathFunction:
    """The path constraints of ``phase`` stacked into one Function; ``trace(fn, name, n_out)``
    turns each constraint's ``fn`` into a Function ``(x, u, p, t)``."""
    outs, lbs, ubs, refs, names, comps = [], [], [], [], [], []
    x, u, p, t = (ca.SX.sym(n, k) for n, k in (("x", nx), ("u", nu), ("p", npar), ("t", 1)))
    for c in phase.path:
        val = trace(c.fn, f"path[{phase.name}.{c.name}]", None)(x, u, p, t)
        n = val.numel()
        outs.append(val)
        lbs.append(broadcast(c.lower, n, f"path {c.name!r} lower"))
        ubs.append(broadcast(c.upper, n, f"path {c.name!r} upper"))
        ref = broadcast(c.ref, n, f"path {c.name!r} ref")
        if np.any(ref <= 0):
            raise InputError(f"path {c.name!r}: ref must be > 0")
        refs.append(ref)
        names.extend([c.name] * n)
        comps.extend([str(j) if n > 1 else "" for j in range(n)])
    pf = ca.Function(casadi_name(f"path_{phase.name}"), [x, u, p, t], [ca.vertcat(*outs)])
    lb, ub, ref = np.concatenate(lbs), np.concatenate(ubs), np.concatenate(refs)
    if np.any(lb > ub):
        raise InputError(f"phase {phase.name!r}: a path constraint has lower > upper")
    for a in (lb, ub, ref):
        a.setflags(write=False)
    return PathFunction(pf, lb, ub, ref, tuple(names), tuple(comps))


def path_rows(
    rows: ConstraintRows, phase: Phase, grid: PhaseGrid, nodes: Sequence[int], path: PathFunction,
    values: ca.MX, *, single_interval: int | None = None,
) -> None:
    """Rows of the (scaled) path values at ``nodes`` of every interval, interval-major; with
    ``single_interval``, one column (the phase's first or last node) labelled with that interval."""
    end = single_interval is not None
    n_int = 1 if end else grid.n_intervals
    ng, nn = path.size, len(nodes)
    lb, ub = path.lower / path.ref, path.upper / path.ref
    r = np.arange(ng * nn * n_int)
    col = r // ng
    names = np.array(path.names, dtype=object)
    comps = np.array(path.components, dtype=object)
    rows.add(
        values, lower=np.tile(lb, nn * n_int), upper=np.tile(ub, nn * n_int),
        phase=phase.name, name=names[r % ng],
        interval=single_interval if end else col // nn,
        node=np.array(nodes)[col % nn], component=comps[r % ng],
        scale=np.tile(path.ref, nn * n_int), source=None if end else (grid.index, 2),
    )
