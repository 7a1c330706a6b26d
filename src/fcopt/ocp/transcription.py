"""Direct-collocation transcription of an :class:`OCP` into one IPOPT NLP.

The variables follow :class:`~fcopt.ocp.grid.Grid`, all scaled, ``(v - ref0) / (ref - ref0)``.
The collocation defects and path constraints of one interval form one SX Function that is
``map``-ed over the intervals (the Lagrange quadrature a second one), so the symbolic
graph stays small and CasADi sees the repeated structure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from time import perf_counter
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from fcopt.errors import InputError, OptionError, SolverError
from fcopt.ocp.collocation import Collocation, collocation
from fcopt.ocp.grid import Grid, PhaseSymbols
from fcopt.ocp.guess import GuessLike, initial_guess
from fcopt.ocp.model import OCP, Parameter, Symbols, as_function
from fcopt.ocp.rows import (
    ConstraintRows,
    PathFunction,
    boundary_rows,
    initial_state_rows,
    link_rows,
    path_function,
    path_rows,
    phase_bounds,
    phase_variable_bounds,
    scaled_bounds,
    slew_rows,
    variable_table,
)
from fcopt.ocp.solution import PhaseSolution, Solution
from fcopt.ocp.solver import (
    InterruptGuard,
    IterationCallback,
    IterationHook,
    casadi_message,
    compile_nlp,
    default_jit_cache,
    stats_from,
)
from fcopt.ocp.solver import ipopt_options as merged_ipopt_options
from fcopt.ocp.structured import (
    STRUCTURED_FUNCTIONS,
    IntervalBlock,
    structured_derivatives,
)

#: How the NLP derivatives are made (``Transcription(derivatives=...)``): "structured"
#: assembles them from SX derivatives of one interval per phase, "expand" expands the whole
#: NLP to SX, "mx" leaves CasADi's AD on the MX graph.
DERIVATIVES = ("structured", "expand", "mx")
DEFAULT_DERIVATIVES = "structured"

_NLPSOL_RESERVED = ("ipopt", "iteration_callback", "expand")


def derivative_mode(derivatives: str | None, jit: bool) -> str:
    """The derivative mode for ``derivatives`` (None: the default) and ``jit``."""
    if derivatives is not None and derivatives not in DERIVATIVES:
        raise OptionError(f"derivatives must be one of {DERIVATIVES}, got {derivatives!r}")
    if jit:
        if derivatives not in (None, "mx"):
            raise OptionError(f"jit=True compiles CasADi's own MX derivatives (expanded C is unrolled and "
                              f"takes gcc minutes): derivatives must be 'mx', got {derivatives!r}")
        return "mx"
    return derivatives or DEFAULT_DERIVATIVES


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Transcription:
    """A transcribed OCP with its IPOPT solver: build once, solve many times.

    Parameters
    ----------
    ocp
        The problem declaration.
    linear_solver
        "mumps" (default) or "spral"; "pardiso" and HSL solvers are refused.
    ipopt_options
        IPOPT options (``print_level``, ``tol``, ``mu_strategy`` ...), merged over
        :data:`fcopt.ocp.solver.DEFAULT_IPOPT_OPTIONS`.
    nlpsol_options
        Further CasADi ``nlpsol`` options (e.g. ``{"print_time": True}``); with
        ``derivatives="structured"`` not ``grad_f``, ``jac_g`` or ``hess_lag`` (those are
        the structured functions).
    derivatives
        How IPOPT's gradient, constraint Jacobian and Hessian of the Lagrangian are made
        (see :data:`DERIVATIVES` and docs/ocp.md, "Derivatives"):

        - "structured" (default): per phase, the SX Jacobian and Hessian of one interval,
          ``map``-ped over the intervals and scattered into the sparse NLP matrices; the
          few coupling rows and the Mayer term by CasADi's MX AD. Fast to build, and as
          fast per iteration as "expand" (``benchmarks/bench_ocp.py``).
        - "expand": CasADi expands the whole NLP to SX; the build grows with the model
          and the mesh.
        - "mx": CasADi's AD on the MX graph; cheap to build, slower per iteration.

        ``jit=True`` always compiles CasADi's own MX derivatives ("mx").
    jit
        Generate C for the (unexpanded) NLP functions and compile them with gcc, cached in
        ``jit_cache`` (default ``$FCOPT_JIT_CACHE`` or ``~/.cache/fcopt/ocp``) under a hash
        of the serialised NLP graph, so the same transcription (any runtime values) builds
        again in milliseconds without code generation or compiling.
    jit_flags
        Compiler flags for ``jit``.
    live
        Install the iteration callback used by ``solve(callback=...)``; turn off if the
        solver Function must be serialisable.
    map_parallelization
        ``Function.map`` mode for the interval functions, "serial" or "thread".
    """

    def __init__(
        self,
        ocp: OCP,
        *,
        linear_solver: str = "mumps",
        ipopt_options: Mapping[str, Any] | None = None,
        nlpsol_options: Mapping[str, Any] | None = None,
        derivatives: str | None = None,
        jit: bool = False,
        jit_flags: Sequence[str] = ("-O1",),
        jit_cache: str | Path | None = None,
        live: bool = True,
        map_parallelization: str = "serial",
    ) -> None:
        t_start = perf_counter()
        if not isinstance(ocp, OCP):
            raise InputError("ocp must be an OCP")
        if map_parallelization not in ("serial", "thread"):
            raise OptionError(f"map_parallelization must be 'serial' or 'thread', got {map_parallelization!r}")
        self.ocp = ocp
        self.collocation: Collocation = collocation(ocp.degree, ocp.scheme)
        self._ipopt = merged_ipopt_options(linear_solver, ipopt_options)
        self.linear_solver: str = self._ipopt["linear_solver"]
        self._map_mode = map_parallelization
        mode = derivative_mode(derivatives, bool(jit))
        self.grid = Grid.of(ocp, self.collocation)
        self._prepare_declarations()
        self._prepare_functions()
        self._make_variables()
        self._make_nlp()
        self._make_solver(nlpsol_options, mode, bool(jit), tuple(jit_flags), jit_cache, bool(live))
        self.build_time = perf_counter() - t_start

    # ------------------------------------------------------------------ declarations
    def _prepare_declarations(self) -> None:
        o = self.ocp
        self.n_x, self.n_u = o.n_x, o.n_u
        self.n_p = len(o.parameters)
        self.state_ref0 = _frozen(np.array([s.ref0 for s in o.states]))
        self.state_scale = _frozen(np.array([s.scale for s in o.states]))
        self.state_defect_scale = _frozen(np.array([s.defect_scale for s in o.states]))
        self.control_ref0 = _frozen(np.array([c.ref0 for c in o.controls]))
        self.control_scale = _frozen(np.array([c.scale for c in o.controls]))
        # Runtime NLP parameters: declared runtime parameters, then runtime initial states.
        runtime = o.runtime_parameters
        self._runtime_defaults = {p.name: p.value for p in runtime if p.value is not None}
        self._p_names: list[str] = [p.name for p in runtime]
        self._x0_slots: list[tuple[int, list[int]]] = []
        names = [s.name for s in o.states]
        for i, ph in enumerate(o.phases):
            initial = o.runtime_initial_names(ph)
            if initial:
                self._x0_slots.append((i, [names.index(n) for n in initial]))
                self._p_names.extend(f"{ph.name}.x0.{n}" for n in initial)
        self.n_runtime = len(self._p_names)

    def _prepare_functions(self) -> None:
        o = self.ocp
        nx, nu, npar = self.n_x, self.n_u, self.n_p
        # Phases often share one dynamics object: trace it once.
        cache: dict[tuple[int, int | None], ca.Function] = {}

        def fn(obj: Any, name: str, n_out: int | None) -> ca.Function:
            key = (id(obj), n_out)
            if key not in cache:
                cache[key] = as_function(obj, name, nx, nu, npar, n_out)
            return cache[key]

        self._dyn: list[ca.Function] = []
        self._path: list[PathFunction | None] = []
        self._lagr: list[ca.Function | None] = []
        for ph in o.phases:
            dyn = ph.dynamics if ph.dynamics is not None else o.dynamics
            self._dyn.append(fn(dyn, f"dynamics[{ph.name}]", nx))
            self._path.append(path_function(ph, fn, nx, nu, npar) if ph.path else None)
            self._lagr.append(fn(ph.lagrange, f"lagrange[{ph.name}]", 1) if ph.lagrange is not None else None)

    # ------------------------------------------------------------------ variables
    def _make_variables(self) -> None:
        o = self.ocp
        nx, nu = self.n_x, self.n_u
        self._symbols: list[PhaseSymbols] = []
        parts: list[ca.MX] = []
        lbx: list[np.ndarray] = []
        ubx: list[np.ndarray] = []
        t0: Any = 0.0
        for g, ph in zip(self.grid.phases, o.phases, strict=True):
            i, N = g.index, g.n_intervals
            X = ca.MX.sym(f"X_{i}", nx, g.n_nodes)
            U = ca.MX.sym(f"U_{i}", nu, g.n_controls)
            dur = ph.duration
            if dur.is_fixed:
                T = None
                T_row: Any = ca.DM.ones(1, N) * dur.lower
                duration: Any = ca.MX(dur.lower)
            elif o.duration_mode == "scalar":
                T = ca.MX.sym(f"T_{i}", 1)
                T_row = ca.repmat(T * dur.ref, 1, N)
                duration = T * dur.ref
            else:
                T = ca.MX.sym(f"T_{i}", N)
                T_row = (T * dur.ref).T
                duration = T[0] * dur.ref
            self._symbols.append(PhaseSymbols(X, U, T, T_row, duration, t0))
            t0 = t0 + duration
            b = phase_variable_bounds(ph, g, o.states, o.controls)
            parts += [ca.vec(X), ca.vec(U)]
            lbx += [b.x_lower.ravel(order="F"), b.u_lower.ravel(order="F")]
            ubx += [b.x_upper.ravel(order="F"), b.u_upper.ravel(order="F")]
            if T is not None:
                parts.append(T)
                lbx.append(b.t_lower)
                ubx.append(b.t_upper)
        static = o.static_parameters
        self._P = ca.MX.sym("P", len(static))
        parts.append(self._P)
        for prm in static:
            lo, hi = scaled_bounds(prm.lower, prm.upper, prm)
            lbx.append(np.array([lo]))
            ubx.append(np.array([hi]))
        self._w = ca.vertcat(*parts)
        self._lbx = np.concatenate(lbx) if lbx else np.zeros(0)
        self._ubx = np.concatenate(ubx) if ubx else np.zeros(0)
        self.n_variables = self.grid.n_variables
        self.variables = variable_table(self.grid, o.phases, o.states, o.controls, static, self._lbx, self._ubx)
        # Full parameter vector of the dynamics, in declaration order.
        self._pnlp = ca.MX.sym("p", self.n_runtime)
        items, k_s, k_r = [], 0, 0
        for prm in o.parameters:
            if isinstance(prm, Parameter):
                items.append(prm.ref0 + prm.scale * self._P[k_s])
                k_s += 1
            else:
                items.append(self._pnlp[k_r])
                k_r += 1
        self._p_full = ca.vertcat(*items) if items else ca.MX(0, 1)

    # ------------------------------------------------------------------ NLP
    def _interval_exprs(self, li: int) -> tuple[list[ca.SX], list[str], list[ca.SX], ca.SX | None]:
        """SX inputs, outputs (defect, continuity, path) and quadrature of one interval."""
        c = self.collocation
        d = c.degree
        nx, nu, npar = self.n_x, self.n_u, self.n_p
        xb = ca.SX.sym("xb", nx, self.grid.block)
        ua = ca.SX.sym("ua", nu)
        ub = ca.SX.sym("ub", nu)
        h = ca.SX.sym("h")
        ts = ca.SX.sym("ts")
        p = ca.SX.sym("p", npar)
        sx = ca.DM(self.state_scale)
        x0 = ca.DM(self.state_ref0)
        ds = ca.DM(self.state_defect_scale)
        su = ca.DM(self.control_scale)
        u0 = ca.DM(self.control_ref0)
        Ua = u0 + su * ua
        Ub = u0 + su * ub
        linear = self.ocp.control_form == "linear"

        def u_at(tau: float) -> ca.SX:
            return Ua + tau * (Ub - Ua) if linear else Ua

        X = [x0 + sx * xb[:, j] for j in range(self.grid.block)]
        f = self._dyn[li]
        defects = []
        for j in range(1, d + 1):
            tau = float(c.nodes[j])
            dx = sum(float(c.diff[j - 1, r]) * xb[:, r] for r in range(d + 1))
            fj = f(X[j], u_at(tau), p, ts + tau * h)
            defects.append((sx * dx - h * fj) / ds)
        outs = [ca.horzcat(*defects)]
        if not c.end_is_node:
            end = sum(float(c.end[r]) * xb[:, r] for r in range(d + 1))
            outs.append(xb[:, d + 1] - end)
        else:
            outs.append(ca.SX(nx, 0))
        path = self._path[li]
        path_nodes = self._path_nodes(li)
        if path is not None:
            cols = [
                path.fn(X[j], u_at(float(c.nodes[j])), p, ts + float(c.nodes[j]) * h) / ca.DM(path.ref)
                for j in path_nodes
            ]
            outs.append(ca.horzcat(*cols))
        else:
            outs.append(ca.SX(0, len(path_nodes)))
        args = [xb, ua, ub, h, ts, p]
        names = ["xb", "ua", "ub", "h", "ts", "p"]
        lf = self._lagr[li]
        if lf is None:
            return args, names, outs, None
        quad = h * sum(
            float(c.weights[j - 1]) * lf(X[j], u_at(float(c.nodes[j])), p, ts + float(c.nodes[j]) * h)
            for j in range(1, d + 1)
        )
        return args, names, outs, quad

    def _path_nodes(self, li: int) -> list[int]:
        d = self.collocation.degree
        at_starts = self.ocp.phases[li].path_at_ends and not self._path_start_once
        return ([0] if at_starts else []) + list(range(1, d + 1))

    def _unscaled_node(self, S, k: int) -> tuple[ca.MX, ca.MX]:
        """State and control of a phase's mesh node ``k`` (its symbols ``S``) in the model's units."""
        return (ca.DM(self.state_ref0) + ca.DM(self.state_scale) * S.X[:, k],
                ca.DM(self.control_ref0) + ca.DM(self.control_scale) * S.U[:, k])

    @property
    def _path_start_once(self) -> bool:
        # Radau with a continuous (linear) control: an interval's start is the previous interval's
        # last collocation point, state and control alike, so checking it in every interval would
        # duplicate those rows (identical active rows make the KKT system degenerate: IPOPT took
        # 90 instead of 25 iterations on the Flow Comparator's measuring phase). Then only the
        # phase's first node is added, once, in _make_nlp. Gauss's interval starts are no
        # collocation points, and a piecewise-constant control changes at them: each is checked.
        return self.collocation.end_is_node and self.ocp.control_form == "linear"

    def _make_nlp(self) -> None:
        o = self.ocp
        c = self.collocation
        d = c.degree
        nx = self.n_x
        rows = ConstraintRows()
        sym = Symbols(self)
        lagrange: list[ca.MX] = []
        snames = np.array([s.name for s in o.states], dtype=object)
        self._blocks: list[IntervalBlock] = []
        for g, ph, S in zip(self.grid.phases, o.phases, self._symbols, strict=True):
            li, N = g.index, g.n_intervals
            args, names, outs, quad = self._interval_exprs(li)
            F = ca.Function(f"interval_{li}", args, outs, names, ["defect", "continuity", "path"])
            Fm = F.map(N, self._map_mode) if N > 1 else F
            XB = S.X[:, g.block_nodes.ravel().tolist()]
            if o.control_form == "linear":
                UA, UB = S.U[:, :N], S.U[:, 1:]
            else:
                UA = UB = S.U
            H = S.interval_durations * ca.DM(g.fractions).T
            TS = S.start_time + S.interval_durations * ca.DM(g.starts).T
            inputs = (XB, UA, UB, H, TS, self._p_full)
            self._blocks.append(IntervalBlock(ph.name, N, tuple(args), tuple(names), tuple(outs), quad, inputs))
            defect, cont, path_values = Fm(*inputs)
            # Defect rows: vec(nx x (d*N)) -> component fastest, then node, then interval.
            r = np.arange(nx * d * N)
            col = r // nx
            rows.add(
                defect, lower=0.0, upper=0.0, phase=ph.name, name="defect",
                interval=col // d, node=col % d + 1, component=snames[r % nx],
                scale=np.tile(self.state_defect_scale, d * N), source=(li, 0),
            )
            if not c.end_is_node:
                r = np.arange(nx * N)
                rows.add(
                    cont, lower=0.0, upper=0.0, phase=ph.name, name="continuity",
                    interval=r // nx, node=d + 1, component=snames[r % nx],
                    scale=np.tile(np.abs(self.state_scale), N), source=(li, 1),
                )
            path = self._path[li]
            if path is not None:
                if ph.path_at_ends and self._path_start_once:
                    # the phase's first node is no collocation point: checked once
                    g0 = path.fn(*self._unscaled_node(S, 0), self._p_full, S.start_time) / ca.DM(path.ref)
                    path_rows(rows, ph, g, [0], path, g0, single_interval=0)
                path_rows(rows, ph, g, self._path_nodes(li), path, path_values)
                if ph.path_at_ends and not c.end_is_node:
                    # Gauss: the phase end is no collocation point; check it too.
                    gN = path.fn(*self._unscaled_node(S, -1), self._p_full, S.start_time + S.duration) / ca.DM(path.ref)
                    path_rows(rows, ph, g, [d + 1], path, gN, single_interval=N - 1)
            if quad is not None:
                # A separate function, so evaluating the objective (and its gradient) does not
                # run the defects of every interval when the graph is not expanded.
                Q = ca.Function(f"quadrature_{li}", args, [quad], names, ["quad"])
                Qm = Q.map(N, self._map_mode) if N > 1 else Q
                lagrange.append(ca.sum2(Qm(*inputs)))
            if S.T is not None and o.duration_mode == "per_interval" and N > 1:
                rows.add(
                    S.T[1:] - S.T[:-1], lower=0.0, upper=0.0, phase=ph.name, name="duration_link",
                    interval=np.arange(1, N), scale=ph.duration.ref,
                )
            slew_rows(rows, ph, g, S, o.controls, linear=o.control_form == "linear")
        link_rows(rows, o, self._symbols, self.state_scale, self.control_scale)
        initial_state_rows(rows, o, self._symbols, self._x0_slots, self._pnlp, len(o.runtime_parameters),
                           self.state_ref0, self.state_scale)
        boundary_rows(rows, o.boundary, sym)
        J: Any = 0
        self._mayer = ca.MX(0)
        if o.objective is not None:
            try:
                mayer = ca.MX(o.objective(sym))
            except Exception as exc:  # a user callable may raise anything while tracing
                raise InputError(f"objective failed: {exc}") from exc
            if mayer.numel() != 1:
                raise InputError(f"objective must be scalar, got shape {mayer.shape}")
            J = J + mayer
            self._mayer = mayer
        for q in lagrange:
            J = J + q
        self._J = ca.MX(J) / o.objective_scale
        self._rows = rows
        self._g, self.constraints = rows.table()
        self.n_constraints = len(self.constraints)

    # ------------------------------------------------------------------ solver
    def _make_solver(
        self, nlpsol_options: Mapping[str, Any] | None, mode: str, jit: bool,
        jit_flags: tuple[str, ...], jit_cache: str | Path | None, live: bool,
    ) -> None:
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        reserved = _NLPSOL_RESERVED + (STRUCTURED_FUNCTIONS if mode == "structured" else ())
        if nlpsol_options:
            if not isinstance(nlpsol_options, Mapping):
                raise OptionError("nlpsol_options must be a mapping")
            bad = [k for k in nlpsol_options if k in reserved]
            if bad:
                raise OptionError(f"nlpsol_options: set {bad} through the Transcription arguments")
            opts.update(nlpsol_options)
        opts["ipopt"] = dict(self._ipopt)
        if mode == "structured":
            opts.update(structured_derivatives(self._w, self._pnlp, self._blocks, self._rows, self._mayer,
                                               self.ocp.objective_scale, self._map_mode))
        self._callback: IterationCallback | None = None
        if live:
            self._callback = IterationCallback(self.n_variables, self.n_constraints, self.n_runtime)
            opts["iteration_callback"] = self._callback
        nlp = {"x": self._w, "p": self._pnlp, "f": self._J, "g": self._g}
        try:
            if jit:
                key = ca.Function("ocp_nlp", [self._w, self._pnlp], [self._J, self._g]).serialize()
                lib = compile_nlp(
                    key, lambda: ca.nlpsol("ocp", "ipopt", nlp, {"expand": False, "print_time": False}),
                    Path(jit_cache) if jit_cache else default_jit_cache(), jit_flags,
                )
                self._solver = ca.nlpsol("ocp", "ipopt", str(lib), opts)
            else:
                opts["expand"] = mode == "expand"
                self._solver = ca.nlpsol("ocp", "ipopt", nlp, opts)
        except RuntimeError as exc:
            raise OptionError(f"nlpsol rejected the options: {casadi_message(exc)}") from exc
        if self._callback is not None:
            self._callback.solver = self._solver
        self.jit = jit
        self.derivatives = mode

    # ------------------------------------------------------------------ accessors
    @property
    def solver(self) -> ca.Function:
        """The CasADi nlpsol Function (inputs x0, p, lbx, ubx, lbg, ubg)."""
        return self._solver

    @property
    def runtime_names(self) -> tuple[str, ...]:
        """Names of the NLP parameter vector entries (runtime parameters, then x0 slots)."""
        return tuple(self._p_names)

    def dynamics(self, phase: int | str) -> ca.Function:
        """The dynamics of ``phase`` as a Function ``(x, u, p, t) -> xdot``."""
        return self._dyn[self.ocp.phase_index(phase)]

    def path_constraints(self, phase: int | str) -> PathFunction | None:
        """The stacked path constraints of ``phase`` (None without any)."""
        return self._path[self.ocp.phase_index(phase)]

    def set_state_bounds(self, phase: int | str, state: str, lower: float, upper: float) -> None:
        """Replace the bounds of one state at every node of ``phase`` (unscaled values).

        For bounds that depend on the operating point while the structure does not (a bound
        computed from a runtime parameter): the built solver takes the bounds at each solve.
        """
        i = self.ocp.phase_index(phase)
        names = [s.name for s in self.ocp.states]
        if state not in names:
            raise InputError(f"set_state_bounds: unknown state {state!r}; known: {names}")
        j = names.index(state)
        lo, hi = scaled_bounds(lower, upper, self.ocp.states[j])
        g = self.grid.phases[i]
        idx = g.offset_x + j + self.n_x * np.arange(g.n_nodes)
        self._lbx[idx] = lo
        self._ubx[idx] = hi

    def state_bounds(self, phase: int | str) -> tuple[np.ndarray, np.ndarray]:
        """Declared state bounds with the overrides of ``phase`` (unscaled)."""
        return phase_bounds(self.ocp.states, self.ocp.phases[self.ocp.phase_index(phase)])

    def phase_symbols(self, phase: int | str) -> PhaseSymbols:
        """The MX symbols of ``phase``."""
        return self._symbols[self.ocp.phase_index(phase)]

    def boundary_value(self, phase: int | str, where: str, kind: str, name: str | None = None) -> ca.MX:
        """Unscaled MX value of the states or controls (``kind``) at the ``initial`` or
        ``final`` end (``where``) of ``phase``: the vector, or one entry by name."""
        S = self.phase_symbols(phase)
        col = 0 if where == "initial" else -1
        decls = self.ocp.states if kind == "state" else self.ocp.controls
        if kind == "state":
            v = ca.DM(self.state_ref0) + ca.DM(self.state_scale) * S.X[:, col]
        else:
            v = ca.DM(self.control_ref0) + ca.DM(self.control_scale) * S.U[:, col]
        if name is None:
            return v
        for i, decl in enumerate(decls):
            if decl.name == name:
                return v[i]
        raise InputError(f"unknown {kind} {name!r}")

    @property
    def nlp_variables(self) -> ca.MX:
        """The (scaled) NLP variable vector ``w`` as an MX symbol."""
        return self._w

    @property
    def nlp_parameters(self) -> ca.MX:
        """The NLP parameter vector (runtime values, :attr:`runtime_names`) as an MX symbol."""
        return self._pnlp

    @property
    def parameter_symbols(self) -> ca.MX:
        """All parameters as the dynamics see them (declaration order, unscaled)."""
        return self._p_full

    def parameter_symbol(self, name: str) -> ca.MX:
        """A static or runtime parameter by name (unscaled)."""
        for i, prm in enumerate(self.ocp.parameters):
            if prm.name == name:
                return self._p_full[i]
        raise InputError(f"unknown parameter {name!r}")

    # ------------------------------------------------------------------ solve
    def parameter_vector(
        self, params: Mapping[str, float] | None = None, x0: Any = None
    ) -> np.ndarray:
        """The NLP parameter vector from runtime values and the initial state.

        ``x0`` is the initial state of the first phase with ``runtime_initial`` (an array
        over its runtime states, or a mapping by state name); further phases' initial states
        can be passed in ``params`` as ``"<phase>.x0.<state>"``.
        """
        vals: dict[str, float] = dict(self._runtime_defaults)
        if params is not None:
            if not isinstance(params, Mapping):
                raise InputError("params must be a mapping of runtime parameter names to values")
            unknown = set(params) - set(self._p_names)
            if unknown:
                raise InputError(f"params: unknown runtime parameters {sorted(unknown)}; known: {self._p_names}")
            for k, v in params.items():
                try:
                    vals[k] = float(v)
                except (TypeError, ValueError):
                    raise InputError(f"params[{k!r}] must be a number, got {v!r}") from None
        if x0 is not None:
            if not self._x0_slots:
                raise InputError("x0 given but no phase has runtime_initial")
            li, idx = self._x0_slots[0]
            pname = self.ocp.phases[li].name
            names = [self.ocp.states[i].name for i in idx]
            if isinstance(x0, Mapping):
                unknown = set(x0) - set(names)
                if unknown:
                    raise InputError(f"x0: unknown or non-runtime states {sorted(unknown)}")
                for n, v in x0.items():
                    vals[f"{pname}.x0.{n}"] = float(v)
            else:
                arr = np.asarray(x0, dtype=float).ravel()
                if arr.size != len(names):
                    raise InputError(f"x0 must have {len(names)} values ({names}), got {arr.size}")
                for n, v in zip(names, arr, strict=True):
                    vals[f"{pname}.x0.{n}"] = float(v)
        missing = [n for n in self._p_names if n not in vals]
        if missing:
            raise InputError(f"no value for runtime parameters {missing}")
        out = np.array([vals[n] for n in self._p_names], dtype=float)
        if not np.all(np.isfinite(out)):
            raise InputError("runtime parameter values must be finite")
        return out

    def runtime_initial_values(self, p: np.ndarray) -> dict[int, dict[int, float]]:
        """Runtime initial states in ``p``: {phase index: {state index: value}}."""
        out: dict[int, dict[int, float]] = {}
        k = len(self.ocp.runtime_parameters)
        for li, idx in self._x0_slots:
            out[li] = {i: float(p[k + j]) for j, i in enumerate(idx)}
            k += len(idx)
        return out

    def initial_guess(self, guess: GuessLike, p: np.ndarray | None = None) -> np.ndarray:
        """The scaled NLP start vector for ``guess`` (see :meth:`solve`)."""
        return initial_guess(self, guess, self.parameter_vector() if p is None else p)

    def solve(
        self,
        *,
        params: Mapping[str, float] | None = None,
        x0: Any = None,
        guess: GuessLike = None,
        callback: IterationHook | None = None,
    ) -> Solution:
        """Solve the NLP for runtime values ``params``/``x0`` from ``guess``.

        ``guess`` may be a previous :class:`Solution` (interpolated onto this mesh in each
        phase's normalised time), a :class:`~fcopt.ocp.guess.Guess`, a callable
        ``t -> (x, u)``, or None (initial/final values and declared guesses).
        ``callback`` receives an :class:`~fcopt.ocp.solver.IterationInfo` per IPOPT
        iteration; returning True stops IPOPT (status ``User_Requested_Stop``), an
        exception stops it and is re-raised here. Ctrl-C (SIGINT) during the solve stops
        IPOPT and raises KeyboardInterrupt here (see
        :class:`~fcopt.ocp.solver.InterruptGuard`).
        """
        p = self.parameter_vector(params, x0)
        w0 = self.initial_guess(guess, p)
        if callback is not None:
            if self._callback is None:
                raise OptionError("callback needs a Transcription built with live=True")
            if not callable(callback):
                raise OptionError("callback must be callable")
        if self._callback is not None:
            self._callback.arm(callback, self.ocp.objective_scale)
        t = perf_counter()
        with InterruptGuard(record_only=self._callback is not None) as guard:
            try:
                res = self._solver(x0=w0, p=p, lbx=self._lbx, ubx=self._ubx,
                                   lbg=self.constraints.lower, ubg=self.constraints.upper)
            except RuntimeError as exc:
                raise SolverError(f"IPOPT failed: {casadi_message(exc)}") from exc
            finally:
                if self._callback is not None:
                    self._callback.hook = None
        solve_time = perf_counter() - t
        if self._callback is not None and self._callback.error is not None:
            raise self._callback.error
        if guard.interrupted:
            raise KeyboardInterrupt("IPOPT solve interrupted")
        raw = self._solver.stats()
        if raw.get("return_status") == "Invalid_Option":
            raise OptionError("IPOPT rejected an option (see ipopt_options)")
        obj = float(res["f"]) * self.ocp.objective_scale
        stats = stats_from(
            raw, objective=obj, build_time=self.build_time, solve_time=solve_time,
            n_variables=self.n_variables, n_constraints=self.n_constraints,
            linear_solver=self.linear_solver,
        )
        return self._solution(res, p, stats)

    def iterate_solution(self, info: Any, solution: Solution) -> Solution:
        """A solution of an IPOPT iterate (:class:`~fcopt.ocp.solver.IterationInfo` with ``x``
        and ``g``) of the solve that returned ``solution`` (its parameters and statistics, the
        iterate's objective; multipliers zero: an iterate is no KKT point)."""
        if info.x is None or info.g is None:
            raise InputError("iterate_solution: the iteration record carries no iterate")
        zeros = {"lam_x": np.zeros(self.n_variables), "lam_g": np.zeros(self.n_constraints),
                 "lam_p": np.zeros(solution.p.size)}
        stats = replace(solution.stats, objective=float(info.objective))
        return self._solution({"x": info.x, "g": info.g, **zeros}, solution.p, stats)

    def _solution(self, res: Mapping[str, Any], p: np.ndarray, stats: Any) -> Solution:
        w = np.asarray(res["x"]).ravel()
        o = self.ocp
        phases = []
        t0 = 0.0
        for g, ph in zip(self.grid.phases, o.phases, strict=True):
            X, U, T = g.split(w, self.n_x, self.n_u)
            states = (self.state_ref0[:, None] + self.state_scale[:, None] * X).T
            controls = (self.control_ref0[:, None] + self.control_scale[:, None] * U).T
            dur = float(T[0] * ph.duration.ref) if T.size else float(ph.duration.lower)
            mesh_time = t0 + dur * np.concatenate([[0.0], np.cumsum(g.fractions)])
            mesh_time[-1] = t0 + dur
            node_time = t0 + dur * g.node_fraction
            ctime = mesh_time if o.control_form == "linear" else mesh_time[:-1]
            for a in (states, controls, mesh_time, node_time, ctime):
                a.setflags(write=False)
            phases.append(PhaseSolution(
                name=ph.name, t0=t0, duration=dur, fractions=g.fractions.copy(),
                mesh_time=mesh_time, node_time=node_time, states=states,
                control_time=ctime, controls=controls,
                state_names=tuple(s.name for s in o.states),
                control_names=tuple(c.name for c in o.controls),
                control_form=o.control_form, collocation=self.collocation,
            ))
            t0 += dur
        params: dict[str, float] = {}
        off = self.grid.offset_parameters
        static = o.static_parameters
        Ps = w[off:off + len(static)]
        k_s = k_r = 0
        for prm in o.parameters:
            if isinstance(prm, Parameter):
                params[prm.name] = float(prm.ref0 + prm.scale * Ps[k_s])
                k_s += 1
            else:
                params[prm.name] = float(p[k_r])
                k_r += 1
        arrays = {k: np.asarray(res[k]).ravel().copy() for k in ("x", "lam_x", "g", "lam_g", "lam_p")}
        for a in arrays.values():
            a.setflags(write=False)
        return Solution(
            phases=tuple(phases), parameters=MappingProxyType(params),
            objective=stats.objective, stats=stats, constraints=self.constraints,
            variables=self.variables, p=p.copy(), **arrays,
        )


__all__ = ["DEFAULT_DERIVATIVES", "DERIVATIVES", "PathFunction", "Transcription", "derivative_mode"]
