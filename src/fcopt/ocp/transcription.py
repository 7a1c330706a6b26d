"""Direct-collocation transcription of an :class:`OCP` into one IPOPT NLP.

Layout, per phase: state node values ``X`` (n_x x n_nodes), control values ``U``, duration
variables ``T`` (none if fixed, one, or one per interval), then the static parameters.
All variables are scaled, ``(v - ref0) / (ref - ref0)``. The collocation defects and path
constraints of one interval form one SX Function that is ``map``-ed over the intervals
(the Lagrange quadrature a second one), so the symbolic graph stays small and CasADi
sees the repeated structure.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from time import perf_counter
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from fcopt import interrupt
from fcopt.errors import InputError, OptionError, SolverError
from fcopt.ocp.collocation import Collocation, collocation
from fcopt.ocp.model import (
    OCP,
    Control,
    Parameter,
    Phase,
    RuntimeParameter,
    State,
    Symbols,
    as_function,
    casadi_name,
)
from fcopt.ocp.solution import ConstraintTable, PhaseSolution, Solution
from fcopt.ocp.solver import (
    IterationHook,
    _IterationCallback,
    compile_nlp,
    default_jit_cache,
    ipopt_options,
    stats_from,
)

_NLPSOL_RESERVED = ("ipopt", "iteration_callback", "expand")
_STRUCTURED_FUNCTIONS = ("grad_f", "jac_g", "hess_lag")

#: How the NLP derivatives are made (``Problem(derivatives=...)``): "structured" assembles
#: them from SX derivatives of one interval per phase, "expand" expands the whole NLP to
#: SX, "mx" leaves CasADi's AD on the MX graph.
DERIVATIVES = ("structured", "expand", "mx")
DEFAULT_DERIVATIVES = "structured"


@dataclass(frozen=True)
class Guess:
    """An initial guess.

    Parameters
    ----------
    trajectory
        Callable ``t -> (x, u)`` of global time (arrays of n_x and n_u values).
    durations
        Phase durations to assume (default: each :class:`Duration` guess).
    parameters
        Static-parameter guesses by name.
    """

    trajectory: Callable[[float], tuple[Any, Any]] | None = None
    durations: Sequence[float] | None = None
    parameters: Mapping[str, float] | None = None


@dataclass(eq=False)
class _Layout:
    """Symbols, offsets and bounds of one phase (internal)."""

    index: int
    phase: Phase
    n_int: int
    frac: np.ndarray
    cum: np.ndarray
    n_nodes: int
    node_interval: np.ndarray
    node_tau: np.ndarray
    X: ca.MX
    U: ca.MX
    T: ca.MX | None
    T_row: Any = None  # 1 x N interval durations (MX or DM), unscaled
    duration: Any = None  # the phase duration (MX), unscaled
    t0: Any = None  # start time (MX): sum of the earlier durations
    x_lb: np.ndarray | None = None
    x_ub: np.ndarray | None = None
    u_lb: np.ndarray | None = None
    u_ub: np.ndarray | None = None
    T_lb: np.ndarray | None = None
    T_ub: np.ndarray | None = None
    off_x: int = 0
    off_u: int = 0
    off_T: int = 0

    @property
    def node_frac(self) -> np.ndarray:
        """Phase fraction (0..1) of each state node."""
        return self.cum[self.node_interval] + self.node_tau * self.frac[self.node_interval]


class _Rows:
    """Accumulates constraint expressions with bounds, labels and scales."""

    def __init__(self) -> None:
        self.exprs: list[ca.MX] = []
        # Per block: None, or (phase index, output index) of the interval function whose
        # mapped output the block is (structured derivatives replace those blocks).
        self.sources: list[tuple[int, int] | None] = []
        self.offsets: list[int] = []
        self.n = 0
        self.cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("phase", "name", "interval", "node", "component", "lower", "upper", "scale")
        }

    def add(
        self, expr: ca.MX, *, lower: Any, upper: Any, phase: str, name: str,
        interval: Any = -1, node: Any = -1, component: Any = "", scale: Any = 1.0,
        source: tuple[int, int] | None = None,
    ) -> None:
        e = ca.vec(expr)
        n = e.numel()
        if n == 0:
            return
        self.exprs.append(e)
        self.sources.append(source)
        self.offsets.append(self.n)
        self.n += n

        def full(v: Any, dtype: Any) -> np.ndarray:
            a = np.asarray(v, dtype=dtype).ravel()
            return np.full(n, a[0], dtype=dtype) if a.size == 1 else a

        for key, v, dt in (
            ("phase", phase, object), ("name", name, object), ("interval", interval, int),
            ("node", node, int), ("component", component, object), ("lower", lower, float),
            ("upper", upper, float), ("scale", scale, float),
        ):
            arr = full(v, dt)
            if arr.size != n:
                raise InputError(f"constraint {name!r}: {key} has {arr.size} entries, expected {n}")
            self.cols[key].append(arr)

    def table(self) -> tuple[ca.MX, ConstraintTable]:
        g = ca.vertcat(*self.exprs) if self.exprs else ca.MX(0, 1)
        cat = {
            k: (np.concatenate(v) if v else np.zeros(0, dtype=object if k in ("phase", "name", "component") else float))
            for k, v in self.cols.items()
        }
        for k in ("interval", "node"):
            cat[k] = cat[k].astype(int)
        for v in cat.values():
            v.setflags(write=False)
        return g, ConstraintTable(**cat)


def _broadcast(v: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).ravel()
    if a.size == 1:
        return np.full(n, a[0])
    if a.size != n:
        raise InputError(f"{what}: expected 1 or {n} values, got {a.size}")
    return a


def _scaled_bounds(lo: float, hi: float, var: State | Control | Parameter) -> tuple[float, float]:
    a = (lo - var.ref0) / var.scale
    b = (hi - var.ref0) / var.scale
    return (a, b) if var.scale > 0 else (b, a)


def _bound_pair(spec: Any, what: str) -> tuple[float, float]:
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


def _row_entries(A: sp.csr_matrix, zrows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nonzeros of rows ``zrows`` of ``A``: (index into zrows, column, value)."""
    counts = np.diff(A.indptr)[zrows]
    owner = np.repeat(np.arange(zrows.size), counts)
    start = np.repeat(A.indptr[zrows] - (np.cumsum(counts) - counts), counts)
    pos = start + np.arange(owner.size)
    return owner, A.indices[pos], A.data[pos]


def _row_pairs(
    A: sp.csr_matrix, za: np.ndarray, zb: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All products ``A[za[s], i] * A[zb[s], j]``: (s, i, j, value)."""
    ca_ = np.diff(A.indptr)[za]
    cb = np.diff(A.indptr)[zb]
    tot = ca_ * cb
    owner = np.repeat(np.arange(za.size), tot)
    t = np.arange(owner.size) - np.repeat(np.cumsum(tot) - tot, tot)
    nb = cb[owner]
    pa = A.indptr[za][owner] + t // np.maximum(nb, 1)
    pb = A.indptr[zb][owner] + t % np.maximum(nb, 1)
    return owner, A.indices[pa], A.indices[pb], A.data[pa] * A.data[pb]


class _Scatter:
    """A sparse MX matrix summed from vectors of mapped block nonzeros.

    Every source nonzero ``v[s]`` adds ``coef * v[s]`` to one or more entries ``(row, col)``
    of the result. The map is one constant sparse matrix ``S``, so evaluating the result is
    one sparse product ``S @ v`` (duplicates summed, e.g. the Hessian entries of a node that
    two intervals share) and a copy into the fixed sparsity.
    """

    def __init__(self, nrow: int, ncol: int, *, triu: bool = False) -> None:
        self.nrow, self.ncol, self.triu = nrow, ncol, triu
        self.values: list[ca.MX] = []
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.n_src = 0

    def _push(self, values: ca.MX, n: int, row: np.ndarray, col: np.ndarray, src: np.ndarray,
              coef: np.ndarray) -> None:
        if self.triu:
            keep = row <= col
            row, col, src, coef = row[keep], col[keep], src[keep], coef[keep]
        self.parts.append((row, col, src + self.n_src, coef))
        self.values.append(values)
        self.n_src += n

    def add_rows(self, values: ca.MX, rows: np.ndarray, zrows: np.ndarray, A: sp.csr_matrix) -> None:
        """Jacobian blocks: ``out[rows[s], :] += v[s] * A[zrows[s], :]``."""
        owner, col, coef = _row_entries(A, zrows)
        self._push(values, zrows.size, rows[owner], col, owner, coef)

    def add_pairs(self, values: ca.MX, za: np.ndarray, zb: np.ndarray, mirror: np.ndarray,
                  A: sp.csr_matrix) -> None:
        """Hessian blocks: ``out += v[s] * A[za[s]]^T A[zb[s]]``, plus the transpose where
        ``mirror[s]`` (an off-diagonal entry of a triangular block stands for two)."""
        owner, i, j, coef = _row_pairs(A, za, zb)
        m = mirror[owner]
        row = np.concatenate([i, j[m]])
        col = np.concatenate([j, i[m]])
        src = np.concatenate([owner, owner[m]])
        self._push(values, za.size, row, col, src, np.concatenate([coef, coef[m]]))

    def mx(self) -> ca.MX:
        """The assembled sparse matrix (an MX expression of the source vectors)."""
        if not self.parts or not any(p[0].size for p in self.parts):
            return ca.MX(self.nrow, self.ncol)
        row, col, src, coef = (np.concatenate(x) for x in zip(*self.parts))
        key = col.astype(np.int64) * self.nrow + row
        uniq, inv = np.unique(key, return_inverse=True)
        S = sp.coo_matrix((coef, (inv, src)), shape=(uniq.size, self.n_src)).tocsc()
        S.sum_duplicates()
        S.sort_indices()
        S_dm = ca.DM(ca.Sparsity(uniq.size, self.n_src, S.indptr.tolist(), S.indices.tolist()), S.data)
        # Keys sort column-major, so they are the nonzeros of the result in CCS order.
        cols = uniq // self.nrow
        colind = np.searchsorted(cols, np.arange(self.ncol + 1))
        pattern = ca.Sparsity(self.nrow, self.ncol, colind.tolist(), (uniq % self.nrow).tolist())
        return ca.MX(pattern, ca.mtimes(S_dm, ca.vertcat(*self.values)))


def _dm_to_csr(m: ca.DM) -> sp.csr_matrix:
    """A CasADi DM as scipy CSR, explicit zeros dropped (they would add dead entries)."""
    colind, row = m.sparsity().get_ccs()
    A = sp.csc_matrix((np.asarray(m.nonzeros(), dtype=float), row, colind), shape=m.shape).tocsr()
    A.eliminate_zeros()
    return A


class Problem:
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
    expand
        Older switch for the derivative mode: True is ``derivatives="expand"``, False is
        ``"mx"`` (the behaviour before ``derivatives`` existed); None (default) leaves the
        choice to ``derivatives``. A value contradicting ``derivatives`` raises
        :class:`~fcopt.errors.OptionError`.
    derivatives
        How IPOPT's gradient, constraint Jacobian and Hessian of the Lagrangian are made
        (see :data:`DERIVATIVES`, docs/ocp.md "Derivatives"):

        - "structured" (default): per phase, the SX Jacobian and Hessian of one interval,
          ``map``-ped over the intervals and scattered into the sparse NLP matrices; the
          few coupling rows and the Mayer term by CasADi's MX AD. Faster to build than
          "mx" and about as fast per iteration as "expand" (benchmarks/bench_ocp.py).
        - "expand": CasADi expands the whole NLP to SX (build grows with the model and
          the mesh: 4.7-6.7 s on the Flow-Comparator problem).
        - "mx": CasADi's AD on the MX graph (about twice the time per iteration there).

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
        ``Function.map`` mode for the interval functions, "serial" or "thread" (threads
        were slower on the 2-core test machine; this CasADi build has no OpenMP).
    """

    def __init__(
        self,
        ocp: OCP,
        *,
        linear_solver: str = "mumps",
        ipopt_options: Mapping[str, Any] | None = None,
        nlpsol_options: Mapping[str, Any] | None = None,
        expand: bool | None = None,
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
        self._ipopt = _ipopt_merged(linear_solver, ipopt_options)
        self.linear_solver: str = self._ipopt["linear_solver"]
        self._map_mode = map_parallelization
        mode = _derivative_mode(derivatives, expand, bool(jit))
        self._prepare_declarations()
        self._prepare_functions()
        self._make_variables()
        self._make_nlp()
        self._make_solver(nlpsol_options, mode, bool(jit), tuple(jit_flags), jit_cache, bool(live))
        self.build_time = perf_counter() - t_start

    # ------------------------------------------------------------------ declarations
    def _prepare_declarations(self) -> None:
        o = self.ocp
        self._states: tuple[State, ...] = o.states
        self._controls: tuple[Control, ...] = o.controls
        self.n_x, self.n_u = len(o.states), len(o.controls)
        self.n_p = len(o.parameters)
        self._static = [p for p in o.parameters if isinstance(p, Parameter)]
        self._runtime = [p for p in o.parameters if isinstance(p, RuntimeParameter)]
        self._x_ref0 = np.array([s.ref0 for s in o.states])
        self._x_scale = np.array([s.scale for s in o.states])
        self._x_dscale = np.array([s.defect_scale for s in o.states])
        self._u_ref0 = np.array([c.ref0 for c in o.controls])
        self._u_scale = np.array([c.scale for c in o.controls])
        # Runtime NLP parameters: declared runtime parameters, then runtime initial states.
        self._p_names: list[str] = [p.name for p in self._runtime]
        self._x0_slots: list[tuple[int, list[int]]] = []
        for i, ph in enumerate(o.phases):
            names = o._runtime_initial_names(ph)
            if names:
                idx = [self._state_index(n) for n in names]
                self._x0_slots.append((i, idx))
                self._p_names.extend(f"{ph.name}.x0.{n}" for n in names)
        self.n_runtime = len(self._p_names)

    def _state_index(self, name: str) -> int:
        for i, s in enumerate(self._states):
            if s.name == name:
                return i
        raise InputError(f"unknown state {name!r}")

    def _control_index(self, name: str) -> int:
        for i, c in enumerate(self._controls):
            if c.name == name:
                return i
        raise InputError(f"unknown control {name!r}")

    def _phase_index(self, phase: int | str) -> int:
        return self.ocp.phase_index(phase)

    def _prepare_functions(self) -> None:
        o = self.ocp
        nx, nu, npar = self.n_x, self.n_u, self.n_p
        # Phases often share one dynamics object: trace it once.
        cache: dict[tuple[int, int | None], tuple[ca.Function, bool]] = {}

        def fn(obj: Any, name: str, n_out: int | None) -> tuple[ca.Function, bool]:
            key = (id(obj), n_out)
            if key not in cache:
                cache[key] = as_function(obj, name, nx, nu, npar, n_out)
            return cache[key]

        self._dyn: list[ca.Function] = []
        self._path: list[tuple[ca.Function | None, np.ndarray, np.ndarray, np.ndarray, list[str], list[str]]] = []
        self._lagr: list[ca.Function | None] = []
        for ph in o.phases:
            dyn = ph.dynamics if ph.dynamics is not None else o.dynamics
            f, _ = fn(dyn, f"dynamics[{ph.name}]", nx)
            self._dyn.append(f)
            if ph.path:
                outs, lbs, ubs, refs, names, comps = [], [], [], [], [], []
                x, u, p, t = (ca.SX.sym(n, k) for n, k in (("x", nx), ("u", nu), ("p", npar), ("t", 1)))
                for c in ph.path:
                    g, _ = fn(c.fn, f"path[{ph.name}.{c.name}]", None)
                    val = g(x, u, p, t)
                    n = val.numel()
                    outs.append(val)
                    lbs.append(_broadcast(c.lower, n, f"path {c.name!r} lower"))
                    ubs.append(_broadcast(c.upper, n, f"path {c.name!r} upper"))
                    ref = _broadcast(c.ref, n, f"path {c.name!r} ref")
                    if np.any(ref <= 0):
                        raise InputError(f"path {c.name!r}: ref must be > 0")
                    refs.append(ref)
                    names.extend([c.name] * n)
                    comps.extend([str(j) if n > 1 else "" for j in range(n)])
                pf = ca.Function(casadi_name(f"path_{ph.name}"), [x, u, p, t], [ca.vertcat(*outs)])
                lb, ub, ref = np.concatenate(lbs), np.concatenate(ubs), np.concatenate(refs)
                if np.any(lb > ub):
                    raise InputError(f"phase {ph.name!r}: a path constraint has lower > upper")
                self._path.append((pf, lb, ub, ref, names, comps))
            else:
                self._path.append((None, np.zeros(0), np.zeros(0), np.zeros(0), [], []))
            if ph.lagrange is not None:
                lf, _ = fn(ph.lagrange, f"lagrange[{ph.name}]", 1)
                self._lagr.append(lf)
            else:
                self._lagr.append(None)

    # ------------------------------------------------------------------ variables
    def _make_variables(self) -> None:
        o = self.ocp
        c = self.collocation
        d = c.degree
        step = d if c.end_is_node else d + 1
        nx, nu = self.n_x, self.n_u
        self._layouts: list[_Layout] = []
        parts: list[ca.MX] = []
        lbx: list[np.ndarray] = []
        ubx: list[np.ndarray] = []
        off = 0
        t0: Any = 0.0
        for i, ph in enumerate(o.phases):
            N = ph.n_intervals
            frac = np.asarray(ph.mesh, dtype=float)
            cum = np.concatenate([[0.0], np.cumsum(frac)[:-1]])
            n_nodes = N * step + 1
            node_interval = np.minimum(np.arange(n_nodes) // step, N - 1)
            node_j = np.arange(n_nodes) - node_interval * step
            taus = np.append(c.nodes, 1.0)  # index d+1 = interval end (Gauss)
            node_tau = taus[node_j]
            X = ca.MX.sym(f"X_{i}", nx, n_nodes)
            n_c = N + 1 if o.control_form == "linear" else N
            U = ca.MX.sym(f"U_{i}", nu, n_c)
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
            L = _Layout(i, ph, N, frac, cum, n_nodes, node_interval, node_tau, X, U, T)
            L.T_row, L.duration, L.t0 = T_row, duration, t0
            t0 = t0 + duration
            self._layout_bounds(L)
            L.off_x = off
            parts.append(ca.vec(X))
            lbx.append(L.x_lb.ravel(order="F"))
            ubx.append(L.x_ub.ravel(order="F"))
            off += nx * n_nodes
            L.off_u = off
            parts.append(ca.vec(U))
            lbx.append(L.u_lb.ravel(order="F"))
            ubx.append(L.u_ub.ravel(order="F"))
            off += nu * n_c
            L.off_T = off
            if T is not None:
                parts.append(T)
                lbx.append(L.T_lb)
                ubx.append(L.T_ub)
                off += T.numel()
            self._layouts.append(L)
        # Static parameters.
        self._off_P = off
        self._P = ca.MX.sym("P", len(self._static))
        parts.append(self._P)
        for prm in self._static:
            lo, hi = _scaled_bounds(prm.lower, prm.upper, prm)
            lbx.append(np.array([lo]))
            ubx.append(np.array([hi]))
        off += len(self._static)
        self._w = ca.vertcat(*parts)
        self._lbx = np.concatenate(lbx) if lbx else np.zeros(0)
        self._ubx = np.concatenate(ubx) if ubx else np.zeros(0)
        self.n_variables = off
        self.variables = self._variable_table(step)
        # Full parameter vector of the dynamics, in declaration order.
        self._pnlp = ca.MX.sym("p", self.n_runtime)
        items, k_s, k_r = [], 0, 0
        for prm in self.ocp.parameters:
            if isinstance(prm, Parameter):
                items.append(prm.ref0 + prm.scale * self._P[k_s])
                k_s += 1
            else:
                items.append(self._pnlp[k_r])
                k_r += 1
        self._p_full = ca.vertcat(*items) if items else ca.MX(0, 1)

    def _variable_table(self, step: int) -> ConstraintTable:
        """Labels of the NLP variables: name = kind, component = variable name."""
        cols: dict[str, list[np.ndarray]] = {k: [] for k in ("phase", "name", "interval", "node", "component", "scale")}

        def add(phase: str, kind: str, interval: Any, node: Any, comp: Any, scale: Any) -> None:
            n = np.size(comp)
            for key, v, dt in (("phase", phase, object), ("name", kind, object), ("interval", interval, int),
                               ("node", node, int), ("component", comp, object), ("scale", scale, float)):
                a = np.asarray(v, dtype=dt).ravel()
                cols[key].append(np.full(n, a[0], dtype=dt) if a.size == 1 else a)

        snames = np.array([v.name for v in self._states], dtype=object)
        cnames = np.array([v.name for v in self._controls], dtype=object)
        for L in self._layouts:
            nm = L.phase.name
            r = np.arange(self.n_x * L.n_nodes)
            node = r // self.n_x
            k = L.node_interval[node]
            add(nm, "state", k, node - k * step, snames[r % self.n_x], self._x_scale[r % self.n_x])
            n_c = L.U.shape[1]
            if self.n_u:
                r = np.arange(self.n_u * n_c)
                add(nm, "control", r // self.n_u, 0, cnames[r % self.n_u], self._u_scale[r % self.n_u])
            if L.T is not None:
                nT = L.T.numel()
                add(nm, "duration", np.arange(nT) if nT > 1 else -1, -1, np.array([""] * nT, dtype=object),
                    L.phase.duration.ref)
        if self._static:
            add("*", "parameter", -1, -1, np.array([p.name for p in self._static], dtype=object),
                np.array([p.scale for p in self._static]))
        cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}
        for k in ("interval", "node"):
            cat[k] = cat[k].astype(int)
        cat["lower"], cat["upper"] = self._lbx.copy(), self._ubx.copy()
        for v in cat.values():
            v.setflags(write=False)
        return ConstraintTable(**cat)

    def _layout_bounds(self, L: _Layout) -> None:
        ph = L.phase
        nx, nu = self.n_x, self.n_u
        def scaled(decls):
            lb, ub = np.empty(len(decls)), np.empty(len(decls))
            for j, v in enumerate(decls):
                lo, hi = v.lower, v.upper
                if v.name in ph.bounds:
                    lo, hi = _bound_pair(ph.bounds[v.name], f"phase {ph.name!r} bounds[{v.name!r}]")
                lb[j], ub[j] = _scaled_bounds(lo, hi, v)
            return lb, ub

        xlb, xub = scaled(self._states)
        L.x_lb = np.repeat(xlb[:, None], L.n_nodes, axis=1)
        L.x_ub = np.repeat(xub[:, None], L.n_nodes, axis=1)
        n_c = L.U.shape[1]
        ulb, uub = scaled(self._controls)
        L.u_lb = np.repeat(ulb[:, None], n_c, axis=1)
        L.u_ub = np.repeat(uub[:, None], n_c, axis=1)
        for where, col in (("initial", 0), ("final", -1)):
            for name, spec in getattr(ph, where).items():
                lo, hi = _bound_pair(spec, f"phase {ph.name!r} {where}[{name!r}]")
                if any(s.name == name for s in self._states):
                    j = self._state_index(name)
                    a, b = _scaled_bounds(lo, hi, self._states[j])
                    L.x_lb[j, col] = max(L.x_lb[j, col], a)
                    L.x_ub[j, col] = min(L.x_ub[j, col], b)
                else:
                    j = self._control_index(name)
                    a, b = _scaled_bounds(lo, hi, self._controls[j])
                    L.u_lb[j, col] = max(L.u_lb[j, col], a)
                    L.u_ub[j, col] = min(L.u_ub[j, col], b)
        for arr_lb, arr_ub, what in ((L.x_lb, L.x_ub, "state"), (L.u_lb, L.u_ub, "control")):
            if np.any(arr_lb > arr_ub):
                raise InputError(f"phase {ph.name!r}: {what} bounds cross after initial/final/bounds")
        dur = ph.duration
        n_T = 0 if dur.is_fixed else (1 if self.ocp.duration_mode == "scalar" else L.n_int)
        L.T_lb = np.full(n_T, dur.lower / dur.ref)
        L.T_ub = np.full(n_T, dur.upper / dur.ref)

    # ------------------------------------------------------------------ NLP
    def _interval_function(self, li: int) -> tuple[ca.Function, ca.Function | None]:
        """Defects and path values of one interval (one SX Function), and its quadrature."""
        args, names, outs, quad = self._interval_sx[li] = self._interval_exprs(li)
        F = ca.Function(f"interval_{li}", args, outs, names, ["defect", "continuity", "path"])
        if quad is None:
            return F, None
        # A separate function, so evaluating the objective (and its gradient) does not run
        # the defects of every interval when the graph is not expanded.
        return F, ca.Function(f"quadrature_{li}", args, [quad], names, ["quad"])

    def _interval_exprs(self, li: int) -> tuple[list[ca.SX], list[str], list[ca.SX], ca.SX | None]:
        """SX inputs, outputs (defect, continuity, path) and quadrature of one interval."""
        c = self.collocation
        d = c.degree
        nx, nu, npar = self.n_x, self.n_u, self.n_p
        nb = d + 1 if c.end_is_node else d + 2
        xb = ca.SX.sym("xb", nx, nb)
        ua = ca.SX.sym("ua", nu)
        ub = ca.SX.sym("ub", nu)
        h = ca.SX.sym("h")
        ts = ca.SX.sym("ts")
        p = ca.SX.sym("p", npar)
        sx = ca.DM(self._x_scale)
        x0 = ca.DM(self._x_ref0)
        ds = ca.DM(self._x_dscale)
        su = ca.DM(self._u_scale)
        u0 = ca.DM(self._u_ref0)
        Ua = u0 + su * ua
        Ub = u0 + su * ub
        linear = self.ocp.control_form == "linear"

        def u_at(tau: float) -> ca.SX:
            return Ua + tau * (Ub - Ua) if linear else Ua

        X = [x0 + sx * xb[:, j] for j in range(nb)]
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
        pf, _, _, pref, _, _ = self._path[li]
        path_nodes = self._path_nodes(li)
        if pf is not None:
            cols = [
                pf(X[j], u_at(float(c.nodes[j])), p, ts + float(c.nodes[j]) * h) / ca.DM(pref)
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
        at_ends = self.ocp.phases[li].path_at_ends
        return ([0] if at_ends else []) + list(range(1, d + 1))

    def _make_nlp(self) -> None:
        o = self.ocp
        c = self.collocation
        d = c.degree
        step = d if c.end_is_node else d + 1
        nb = d + 1 if c.end_is_node else d + 2
        nx, nu = self.n_x, self.n_u
        rows = _Rows()
        sym = Symbols(self)
        lagrange: list[ca.MX] = []
        snames = np.array([s.name for s in self._states], dtype=object)
        # Each phase's interval expressions and mapped inputs, for the structured derivatives.
        self._interval_sx: dict[int, tuple[list[ca.SX], list[str], list[ca.SX], ca.SX | None]] = {}
        self._interval_inputs: list[tuple[Any, ...]] = []
        for L in self._layouts:
            ph, N = L.phase, L.n_int
            F, Q = self._interval_function(L.index)
            Fm = F.map(N, self._map_mode) if N > 1 else F
            idx = [k * step + j for k in range(N) for j in range(nb)]
            XB = L.X[:, idx]
            if o.control_form == "linear":
                UA, UB = L.U[:, :N], L.U[:, 1:]
            else:
                UA = UB = L.U
            H = L.T_row * ca.DM(L.frac).T
            TS = L.t0 + L.T_row * ca.DM(L.cum).T
            self._interval_inputs.append((XB, UA, UB, H, TS, self._p_full))
            defect, cont, path = Fm(XB, UA, UB, H, TS, self._p_full)
            # Defect rows: vec(nx x (d*N)) -> component fastest, then node, then interval.
            r = np.arange(nx * d * N)
            col = r // nx
            rows.add(
                defect, lower=0.0, upper=0.0, phase=ph.name, name="defect",
                interval=col // d, node=col % d + 1, component=snames[r % nx],
                scale=np.tile(self._x_dscale, d * N), source=(L.index, 0),
            )
            if not c.end_is_node:
                r = np.arange(nx * N)
                rows.add(
                    cont, lower=0.0, upper=0.0, phase=ph.name, name="continuity",
                    interval=r // nx, node=d + 1, component=snames[r % nx],
                    scale=np.tile(np.abs(self._x_scale), N), source=(L.index, 1),
                )
            pf, plb, pub, pref, pnames, pcomps = self._path[L.index]
            if pf is not None:
                ng = plb.size
                pn = self._path_nodes(L.index)
                r = np.arange(ng * len(pn) * N)
                col = r // ng
                names = np.array(pnames, dtype=object)
                rows.add(
                    path, lower=np.tile(plb / pref, len(pn) * N), upper=np.tile(pub / pref, len(pn) * N),
                    phase=ph.name, name=names[r % ng], interval=col // len(pn),
                    node=np.array(pn)[col % len(pn)], component=np.array(pcomps, dtype=object)[r % ng],
                    scale=np.tile(pref, len(pn) * N), source=(L.index, 2),
                )
                if ph.path_at_ends and not c.end_is_node:
                    # Gauss: the phase end is no collocation point; check it too.
                    xN = ca.DM(self._x_ref0) + ca.DM(self._x_scale) * L.X[:, -1]
                    uN = ca.DM(self._u_ref0) + ca.DM(self._u_scale) * L.U[:, -1]
                    gN = pf(xN, uN, self._p_full, L.t0 + L.duration) / ca.DM(pref)
                    rows.add(
                        gN, lower=plb / pref, upper=pub / pref, phase=ph.name, name=names,
                        interval=N - 1, node=d + 1, component=np.array(pcomps, dtype=object), scale=pref,
                    )
            if Q is not None:
                Qm = Q.map(N, self._map_mode) if N > 1 else Q
                lagrange.append(ca.sum2(Qm(XB, UA, UB, H, TS, self._p_full)))
            if L.T is not None and o.duration_mode == "per_interval" and N > 1:
                rows.add(
                    L.T[1:] - L.T[:-1], lower=0.0, upper=0.0, phase=ph.name, name="duration_link",
                    interval=np.arange(1, N), scale=ph.duration.ref,
                )
            self._slew_rows(rows, L)
        self._link_rows(rows)
        self._initial_rows(rows)
        for bc in o.boundary:
            try:
                val = ca.vec(ca.MX(bc.fn(sym)))
            except Exception as exc:  # a user callable may raise anything while tracing
                raise InputError(f"boundary constraint {bc.name!r} failed: {exc}") from exc
            n = val.numel()
            lo = _broadcast(bc.lower, n, f"boundary {bc.name!r} lower")
            hi = _broadcast(bc.upper, n, f"boundary {bc.name!r} upper")
            ref = _broadcast(bc.ref, n, f"boundary {bc.name!r} ref")
            if np.any(ref <= 0) or np.any(lo > hi):
                raise InputError(f"boundary {bc.name!r}: needs ref > 0 and lower <= upper")
            rows.add(
                val / ca.DM(ref), lower=lo / ref, upper=hi / ref, phase="*", name=bc.name,
                component=[str(j) if n > 1 else "" for j in range(n)], scale=ref,
            )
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
        self._J = ca.MX(J) / o.objective_ref
        self._rows = rows
        self._g, self.constraints = rows.table()
        self.n_constraints = len(self.constraints)

    def _slew_rows(self, rows: _Rows, L: _Layout) -> None:
        N = L.n_int
        ref = L.phase.duration.ref
        for j, cd in enumerate(self._controls):
            if cd.rate is None:
                continue
            r = cd.rate
            du = cd.scale * (L.U[j, 1:] - L.U[j, :-1])
            if self.ocp.control_form == "linear":
                h = L.T_row * ca.DM(L.frac).T  # 1 x N
                href = ref * L.frac
                ivals = np.arange(N)
            else:
                if N < 2:
                    continue
                Hk = L.T_row * ca.DM(L.frac).T
                h = 0.5 * (Hk[:, :-1] + Hk[:, 1:])
                href = ref * 0.5 * (L.frac[:-1] + L.frac[1:])
                ivals = np.arange(1, N)
            # Linear in U and T: du - r h <= 0 and du + r h >= 0, in units of r * h_ref.
            sc = ca.DM(r * href).T
            rows.add((du - r * h) / sc, lower=-math.inf, upper=0.0, phase=L.phase.name,
                     name="slew_upper", interval=ivals, component=cd.name, scale=r * href)
            rows.add((du + r * h) / sc, lower=0.0, upper=math.inf, phase=L.phase.name,
                     name="slew_lower", interval=ivals, component=cd.name, scale=r * href)

    def _link_rows(self, rows: _Rows) -> None:
        for L in self._layouts[1:]:
            prev = self._layouts[L.index - 1]
            ph = L.phase
            for kind, spec, names, mats in (
                ("state", ph.link_states, [s.name for s in self._states], (L.X, prev.X)),
                ("control", ph.link_controls, [c.name for c in self._controls], (L.U, prev.U)),
            ):
                if spec is False or not names:
                    continue
                sel = names if spec is True else list(spec)
                idx = [names.index(n) for n in sel]
                cur, old = mats
                scale = np.abs(self._x_scale if kind == "state" else self._u_scale)[idx]
                rows.add(cur[idx, 0] - old[idx, -1], lower=0.0, upper=0.0, phase=ph.name,
                         name=f"link_{kind}", interval=0, node=0,
                         component=np.array(sel, dtype=object), scale=scale)

    def _initial_rows(self, rows: _Rows) -> None:
        k = len(self._runtime)
        for li, idx in self._x0_slots:
            L = self._layouts[li]
            n = len(idx)
            target = (self._pnlp[k:k + n] - ca.DM(self._x_ref0[idx])) / ca.DM(self._x_scale[idx])
            rows.add(L.X[idx, 0] - target, lower=0.0, upper=0.0, phase=L.phase.name,
                     name="initial_state", interval=0, node=0,
                     component=np.array([self._states[i].name for i in idx], dtype=object),
                     scale=np.abs(self._x_scale[idx]))
            k += n

    def _boundary_value(self, li: int, where: str, kind: str, name: str | None) -> ca.MX:
        L = self._layouts[li]
        col = 0 if where == "initial" else -1
        if kind == "state":
            v = ca.DM(self._x_ref0) + ca.DM(self._x_scale) * L.X[:, col]
            return v if name is None else v[self._state_index(name)]
        v = ca.DM(self._u_ref0) + ca.DM(self._u_scale) * L.U[:, col]
        return v if name is None else v[self._control_index(name)]

    def _parameter_expr(self, name: str) -> ca.MX:
        for i, prm in enumerate(self.ocp.parameters):
            if prm.name == name:
                return self._p_full[i]
        raise InputError(f"unknown parameter {name!r}")

    # ------------------------------------------------------------------ derivatives
    def _mapped(self, fn: ca.Function, n: int) -> ca.Function:
        """``fn`` mapped over ``n`` intervals (``fn`` itself for one)."""
        return fn.map(n, self._map_mode) if n > 1 else fn

    def _structured_derivatives(self) -> dict[str, ca.Function]:
        """``grad_f``, ``jac_g`` and ``hess_lag`` for nlpsol, built from per-interval blocks.

        The interval rows and the Lagrange quadrature are a sum over intervals of SX
        functions of the interval's inputs ``z_k = A_k w + b``, an affine map of the NLP
        variables (node selections, ``h`` and ``t`` linear in the durations, static
        parameters). Their Jacobian and Hessian are therefore ``dF/dz A_k`` and
        ``A_k^T d2(lam_k^T F)/dz2 A_k``: the blocks come from one SX Function per phase
        (exact SX AD of one interval, ``map``-ped), and the constant ``A_k`` turns into one
        sparse scatter (:class:`_Scatter`). The remaining rows (links, slew, duration links,
        runtime initial states, boundary constraints) and the Mayer term are small and
        keep CasADi's MX AD.

        Returns
        -------
        dict
            nlpsol options ``grad_f`` ((x, p) -> (f, grad)), ``jac_g`` ((x, p) -> (g, jac))
            and ``hess_lag`` ((x, p, lam_f, lam_g) -> upper triangle, as IPOPT's interface
            asserts).
        """
        w, pn = self._w, self._pnlp
        nw, ng = self.n_variables, self.n_constraints
        ref = float(self.ocp.objective_ref)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", ng)
        rows = self._rows
        offset = {src: off for src, off in zip(rows.sources, rows.offsets) if src is not None}
        jac, hess, grad = _Scatter(ng, nw), _Scatter(nw, nw, triu=True), _Scatter(1, nw)
        mapped_rows: dict[tuple[int, int], ca.MX] = {}
        quads: list[ca.MX] = []
        for L in self._layouts:
            li, N = L.index, L.n_int
            args, names, outs, quad = self._interval_sx[li]
            inputs = self._interval_inputs[li]
            # Rows of the stacked mapped inputs (all intervals) per interval and input entry.
            sizes = [a.numel() for a in args]
            zrow_parts, base = [], 0
            for i, n in enumerate(sizes):
                if i < len(args) - 1:
                    zrow_parts.append(base + np.arange(N)[:, None] * n + np.arange(n)[None, :])
                    base += N * n
                else:  # the parameter vector is the same for every interval
                    zrow_parts.append(np.broadcast_to(base + np.arange(n), (N, n)))
                    base += n
            zrow_all = np.hstack(zrow_parts)
            # The inputs are affine in w, so their Jacobian A is constant: evaluate it once.
            Z = ca.vertcat(*[ca.vec(ca.MX(a)) for a in inputs])
            dZ = ca.jacobian(Z, w)
            if ca.depends_on(dZ, w):  # the block formulas below would be wrong
                raise SolverError(f"phase {L.phase.name!r}: interval inputs are not affine in the NLP variables")
            A = _dm_to_csr(ca.Function("zmap", [w, pn], [dZ])(np.zeros(nw), np.zeros(pn.numel())))
            # Differentiate only by the inputs that vary with w (not h of a fixed duration,
            # nor runtime parameters, which may be many).
            used = np.flatnonzero((np.diff(A.indptr)[zrow_all] > 0).any(axis=0))
            zrow = zrow_all[:, used]
            zs = ca.vertcat(*[ca.vec(a) for a in args])[used.tolist()]
            # Global constraint row of each interval output entry.
            y = ca.vertcat(*[ca.vec(o) for o in outs])
            m = y.numel()
            grow = np.zeros((N, m), dtype=np.int64)
            lo = 0
            for o, out in enumerate(outs):
                n = out.numel()
                if n:
                    grow[:, lo:lo + n] = offset[(li, o)] + np.arange(N)[:, None] * n + np.arange(n)[None, :]
                lo += n

            # Jacobian block dF/dz (values and block nonzeros from one evaluation).
            Jy = ca.jacobian(y, zs)
            r_e, c_e = (np.asarray(v, dtype=np.int64) for v in Jy.sparsity().get_triplet())
            JF = self._mapped(ca.Function(f"interval_jac_{li}", args, [*outs, Jy.nz[:]], names,
                                          ["defect", "continuity", "path", "jac"]), N)
            res = JF(*inputs)
            for o in range(len(outs)):
                mapped_rows[(li, o)] = ca.vec(res[o])
            jac.add_rows(ca.vec(res[-1]), grow[:, r_e].ravel(), zrow[:, c_e].ravel(), A)
            # Hessian block of lam^T F (+ lam_f q / objective_ref), upper triangle.
            lam_y = ca.SX.sym("lam_y", m)
            lag = ca.dot(lam_y, y)
            extra: list[ca.SX] = [lam_y]
            if quad is not None:
                lam_q = ca.SX.sym("lam_q")
                lag = lag + lam_q * quad
                extra.append(lam_q)
            Hb = ca.triu(ca.hessian(lag, zs)[0])
            a_e, b_e = (np.asarray(v, dtype=np.int64) for v in Hb.sparsity().get_triplet())
            HF = self._mapped(ca.Function(f"interval_hess_{li}", [*args, *extra], [Hb.nz[:]]), N)
            LAMY = ca.reshape(lam_g[grow.ravel().tolist()], m, N)
            hargs = [*inputs, LAMY] + ([lam_f / ref] if quad is not None else [])
            hess.add_pairs(ca.vec(HF(*hargs)), zrow[:, a_e].ravel(), zrow[:, b_e].ravel(),
                           np.tile(a_e != b_e, N), A)
            if quad is not None:
                dq = ca.jacobian(quad, zs)
                _, q_e = (np.asarray(v, dtype=np.int64) for v in dq.sparsity().get_triplet())
                QF = self._mapped(ca.Function(f"interval_quad_grad_{li}", args, [quad, dq.nz[:]]), N)
                q, dqv = QF(*inputs)
                quads.append(ca.sum2(q))
                grad.add_rows(ca.vec(dqv) / ref, np.zeros(N * q_e.size, dtype=np.int64),
                              zrow[:, q_e].ravel(), A)
        # The rest: CasADi's MX AD on the coupling rows (interval rows are structural zeros).
        coupling = ca.vertcat(*[e if src is None else ca.MX(e.numel(), 1)
                                for e, src in zip(rows.exprs, rows.sources)])
        g = ca.vertcat(*[e if src is None else mapped_rows[src] for e, src in zip(rows.exprs, rows.sources)])
        mayer = ca.MX(self._mayer) / ref
        f = mayer + sum(quads, ca.MX(0)) / ref
        J = jac.mx() + ca.jacobian(coupling, w)
        G = grad.mx().T + ca.gradient(mayer, w)
        H = hess.mx() + ca.triu(ca.hessian(ca.dot(lam_g, coupling) + lam_f * mayer, w)[0])
        return {
            "grad_f": ca.Function("ocp_grad_f", [w, pn], [f, G], ["x", "p"], ["f", "grad_f_x"]),
            "jac_g": ca.Function("ocp_jac_g", [w, pn], [g, J], ["x", "p"], ["g", "jac_g_x"]),
            "hess_lag": ca.Function("ocp_hess_lag", [w, pn, lam_f, lam_g], [H],
                                    ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
        }

    # ------------------------------------------------------------------ solver
    def _make_solver(
        self, nlpsol_options: Mapping[str, Any] | None, mode: str, jit: bool,
        jit_flags: tuple[str, ...], jit_cache: str | Path | None, live: bool,
    ) -> None:
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        reserved = _NLPSOL_RESERVED + (_STRUCTURED_FUNCTIONS if mode == "structured" else ())
        if nlpsol_options:
            if not isinstance(nlpsol_options, Mapping):
                raise OptionError("nlpsol_options must be a mapping")
            bad = [k for k in nlpsol_options if k in reserved]
            if bad:
                raise OptionError(f"nlpsol_options: set {bad} through the Problem arguments")
            opts.update(nlpsol_options)
        opts["ipopt"] = dict(self._ipopt)
        opts["expand"] = mode == "expand"
        if mode == "structured":
            opts.update(self._structured_derivatives())
        self._callback: _IterationCallback | None = None
        nlp = {"x": self._w, "p": self._pnlp, "f": self._J, "g": self._g}
        try:
            if jit:
                key = ca.Function("ocp_nlp", [self._w, self._pnlp], [self._J, self._g]).serialize()
                lib = compile_nlp(
                    key, lambda: ca.nlpsol("ocp", "ipopt", nlp, {"expand": False, "print_time": False}),
                    Path(jit_cache) if jit_cache else default_jit_cache(), jit_flags,
                )
                opts.pop("expand")
                if live:
                    self._callback = _IterationCallback(self.n_variables, self.n_constraints, self.n_runtime)
                    opts["iteration_callback"] = self._callback
                self._solver = ca.nlpsol("ocp", "ipopt", str(lib), opts)
            else:
                if live:
                    self._callback = _IterationCallback(self.n_variables, self.n_constraints, self.n_runtime)
                    opts["iteration_callback"] = self._callback
                self._solver = ca.nlpsol("ocp", "ipopt", nlp, opts)
        except RuntimeError as exc:
            raise OptionError(f"nlpsol rejected the options: {_casadi_message(exc)}") from exc
        if self._callback is not None:
            self._callback.solver = self._solver
        self.jit = jit
        self.derivatives = mode
        self.expand = mode == "expand"

    @property
    def solver(self) -> ca.Function:
        """The CasADi nlpsol Function (inputs x0, p, lbx, ubx, lbg, ubg)."""
        return self._solver

    @property
    def runtime_names(self) -> tuple[str, ...]:
        """Names of the NLP parameter vector entries (runtime parameters, then x0 slots)."""
        return tuple(self._p_names)

    # ------------------------------------------------------------------ solve
    def parameter_vector(
        self, params: Mapping[str, float] | None = None, x0: Any = None
    ) -> np.ndarray:
        """The NLP parameter vector from runtime values and the initial state.

        ``x0`` is the initial state of the first phase with ``runtime_initial`` (an array
        over its runtime states, or a mapping by state name); further phases' initial states
        can be passed in ``params`` as ``"<phase>.x0.<state>"``.
        """
        vals: dict[str, float] = {p.name: p.value for p in self._runtime if p.value is not None}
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
            names = [self._states[i].name for i in idx]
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
                for n, v in zip(names, arr):
                    vals[f"{pname}.x0.{n}"] = float(v)
        missing = [n for n in self._p_names if n not in vals]
        if missing:
            raise InputError(f"no value for runtime parameters {missing}")
        out = np.array([vals[n] for n in self._p_names], dtype=float)
        if not np.all(np.isfinite(out)):
            raise InputError("runtime parameter values must be finite")
        return out

    def solve(
        self,
        *,
        params: Mapping[str, float] | None = None,
        x0: Any = None,
        guess: Solution | Guess | Callable[[float], tuple[Any, Any]] | None = None,
        callback: IterationHook | None = None,
    ) -> Solution:
        """Solve the NLP for runtime values ``params``/``x0`` from ``guess``.

        ``guess`` may be a previous :class:`Solution` (interpolated onto this mesh in each
        phase's normalised time), a :class:`Guess`, a callable ``t -> (x, u)``, or None
        (bounds, initial/final values and declared guesses). ``callback`` receives an
        :class:`~fcopt.ocp.solver.IterationInfo` per IPOPT iteration; returning True stops.
        """
        p = self.parameter_vector(params, x0)
        w0 = self.initial_guess(guess, p)
        if callback is not None:
            if self._callback is None:
                raise OptionError("callback needs a Problem built with live=True")
            if not callable(callback):
                raise OptionError("callback must be callable")
        if self._callback is not None:
            self._callback.hook = callback
            self._callback.error = None
        t = perf_counter()
        try:
            with interrupt.deferred():  # Ctrl-C stops IPOPT through the callback, then raises
                res = self._solver(x0=w0, p=p, lbx=self._lbx, ubx=self._ubx,
                                   lbg=self.constraints.lower, ubg=self.constraints.upper)
        except RuntimeError as exc:
            raise SolverError(f"IPOPT failed: {_casadi_message(exc)}") from exc
        finally:
            if self._callback is not None:
                self._callback.hook = None
        solve_time = perf_counter() - t
        if self._callback is not None and self._callback.error is not None:
            raise self._callback.error
        raw = self._solver.stats()
        if raw.get("return_status") == "Invalid_Option":
            raise OptionError("IPOPT rejected an option (see ipopt_options)")
        obj = float(res["f"]) * self.ocp.objective_ref
        stats = stats_from(
            raw, objective=obj, build_time=self.build_time, solve_time=solve_time,
            n_variables=self.n_variables, n_constraints=self.n_constraints,
            linear_solver=self.linear_solver,
        )
        return self._solution(res, p, stats)

    def _solution(self, res: Mapping[str, Any], p: np.ndarray, stats: Any) -> Solution:
        w = np.asarray(res["x"]).ravel()
        phases = []
        t0 = 0.0
        o = self.ocp
        for L in self._layouts:
            X, U, T = self._split(L, w)
            states = (self._x_ref0[:, None] + self._x_scale[:, None] * X).T
            controls = (self._u_ref0[:, None] + self._u_scale[:, None] * U).T
            dur = float(T[0]) if T.size else float(L.phase.duration.lower)
            mesh_time = t0 + dur * np.concatenate([[0.0], np.cumsum(L.frac)])
            mesh_time[-1] = t0 + dur
            node_time = t0 + dur * L.node_frac
            ctime = mesh_time if o.control_form == "linear" else mesh_time[:-1]
            for a in (states, controls, mesh_time, node_time, ctime):
                a.setflags(write=False)
            phases.append(PhaseSolution(
                name=L.phase.name, t0=t0, duration=dur, fractions=L.frac.copy(),
                mesh_time=mesh_time, node_time=node_time, states=states,
                control_time=ctime, controls=controls,
                state_names=tuple(s.name for s in self._states),
                control_names=tuple(c.name for c in self._controls),
                control_form=o.control_form, collocation=self.collocation,
            ))
            t0 += dur
        params: dict[str, float] = {}
        Ps = w[self._off_P:self._off_P + len(self._static)]
        k_s = k_r = 0
        for prm in o.parameters:
            if isinstance(prm, Parameter):
                params[prm.name] = float(prm.ref0 + prm.scale * Ps[k_s])
                k_s += 1
            else:
                params[prm.name] = float(p[k_r])
                k_r += 1
        arrays = {k: np.asarray(res[k]).ravel().copy() for k in ("x", "lam_x", "g", "lam_g")}
        for a in arrays.values():
            a.setflags(write=False)
        return Solution(
            phases=tuple(phases), parameters=MappingProxyType(params),
            objective=stats.objective, stats=stats, constraints=self.constraints,
            variables=self.variables, p=p.copy(), **arrays,
        )

    def _split(self, L: _Layout, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nx, nu = self.n_x, self.n_u
        n_c = L.U.shape[1]
        X = w[L.off_x:L.off_x + nx * L.n_nodes].reshape((nx, L.n_nodes), order="F")
        U = w[L.off_u:L.off_u + nu * n_c].reshape((nu, n_c), order="F")
        nT = 0 if L.T is None else L.T.numel()
        T = w[L.off_T:L.off_T + nT] * L.phase.duration.ref
        return X, U, T

    # ------------------------------------------------------------------ guesses
    def initial_guess(self, guess: Any, p: np.ndarray | None = None) -> np.ndarray:
        """The scaled NLP start vector for ``guess`` (see :meth:`solve`)."""
        if p is None:
            p = self.parameter_vector()
        w = np.zeros(self.n_variables)
        o = self.ocp
        if guess is not None and not isinstance(guess, (Solution, Guess)) and callable(guess):
            guess = Guess(trajectory=guess)
        if guess is not None and not isinstance(guess, (Solution, Guess)):
            raise InputError("guess must be a Solution, a Guess, a callable t -> (x, u) or None")
        if isinstance(guess, Solution) and len(guess.phases) != len(o.phases):
            raise InputError(f"guess has {len(guess.phases)} phases, the problem {len(o.phases)}")
        durations = self._guess_durations(guess)
        x0_vals = self._runtime_x0(p)
        t0 = 0.0
        for L, dur in zip(self._layouts, durations):
            frac_nodes = L.node_frac
            mesh_frac = np.concatenate([[0.0], np.cumsum(L.frac)])
            mesh_frac[-1] = 1.0
            if o.control_form == "linear":
                cfrac = mesh_frac
            else:
                cfrac = 0.5 * (mesh_frac[:-1] + mesh_frac[1:])
            if isinstance(guess, Solution):
                old = guess.phases[L.index]
                X = old.state(old.t0 + frac_nodes * old.duration)
                U = old.control(old.t0 + cfrac * old.duration)
            elif isinstance(guess, Guess) and guess.trajectory is not None:
                X, U = self._sample(guess.trajectory, t0 + frac_nodes * dur, t0 + cfrac * dur)
            else:
                X, U = self._default_profiles(L, frac_nodes, cfrac, x0_vals.get(L.index, {}))
            Xs = (X.T - self._x_ref0[:, None]) / self._x_scale[:, None]
            Us = (U.T - self._u_ref0[:, None]) / self._u_scale[:, None] if self.n_u else np.zeros((0, len(cfrac)))
            w[L.off_x:L.off_x + Xs.size] = Xs.ravel(order="F")
            w[L.off_u:L.off_u + Us.size] = Us.ravel(order="F")
            if L.T is not None:
                w[L.off_T:L.off_T + L.T.numel()] = dur / L.phase.duration.ref
            t0 += dur
        pg: dict[str, float] = {}
        if isinstance(guess, Solution):
            pg = dict(guess.parameters)
        elif isinstance(guess, Guess) and guess.parameters:
            pg = dict(guess.parameters)
            unknown = set(pg) - {p_.name for p_ in self._static}
            if unknown:
                raise InputError(f"guess parameters: unknown static parameters {sorted(unknown)}")
        for k, prm in enumerate(self._static):
            v = pg.get(prm.name, prm.default_guess())
            w[self._off_P + k] = (v - prm.ref0) / prm.scale
        if not np.all(np.isfinite(w)):
            raise InputError("initial guess has non-finite values")
        return w

    def _guess_durations(self, guess: Any) -> list[float]:
        o = self.ocp
        if isinstance(guess, Solution):
            return [float(ph.duration) for ph in guess.phases]
        if isinstance(guess, Guess) and guess.durations is not None:
            durs = [float(v) for v in guess.durations]
            if len(durs) != len(o.phases) or any(not (v > 0 and math.isfinite(v)) for v in durs):
                raise InputError(f"guess durations must be {len(o.phases)} positive numbers")
            return durs
        return [ph.duration.guess for ph in o.phases]

    def _runtime_x0(self, p: np.ndarray) -> dict[int, dict[int, float]]:
        out: dict[int, dict[int, float]] = {}
        k = len(self._runtime)
        for li, idx in self._x0_slots:
            out[li] = {i: float(p[k + j]) for j, i in enumerate(idx)}
            k += len(idx)
        return out

    def _sample(self, fn: Callable, tx: np.ndarray, tu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nx, nu = self.n_x, self.n_u
        X = np.empty((tx.size, nx))
        U = np.empty((tu.size, nu))
        try:
            for i, t in enumerate(tx):
                X[i] = np.asarray(fn(float(t))[0], dtype=float).ravel()
            for i, t in enumerate(tu):
                U[i] = np.asarray(fn(float(t))[1], dtype=float).ravel() if nu else np.zeros(0)
        except (ValueError, TypeError, IndexError) as exc:
            raise InputError(f"guess trajectory must return (x[{nx}], u[{nu}]): {exc}") from exc
        return X, U

    def _default_profiles(
        self, L: _Layout, fx: np.ndarray, fu: np.ndarray, x0: Mapping[int, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        ph = L.phase
        X = np.empty((fx.size, self.n_x))
        for j, s in enumerate(self._states):
            lo, hi = s.lower, s.upper
            if s.name in ph.bounds:
                lo, hi = _bound_pair(ph.bounds[s.name], s.name)
            a = x0.get(j, _point(ph.initial.get(s.name)))
            b = _point(ph.final.get(s.name))
            base = min(max(s.default_guess(), lo), hi)
            a = base if a is None else a
            b = a if b is None else b
            X[:, j] = a + (b - a) * fx
        U = np.empty((fu.size, self.n_u))
        for j, cd in enumerate(self._controls):
            lo, hi = cd.lower, cd.upper
            if cd.name in ph.bounds:
                lo, hi = _bound_pair(ph.bounds[cd.name], cd.name)
            U[:, j] = min(max(cd.default_guess(), lo), hi)
        return X, U


def _derivative_mode(derivatives: str | None, expand: bool | None, jit: bool) -> str:
    """The derivative mode from ``derivatives`` and the older ``expand`` flag."""
    if derivatives is not None and derivatives not in DERIVATIVES:
        raise OptionError(f"derivatives must be one of {DERIVATIVES}, got {derivatives!r}")
    if expand is not None:
        # bool() as before derivatives existed, for 0/1 and numpy booleans; not for strings.
        if not isinstance(expand, (bool, int, np.bool_)) or expand not in (0, 1):
            raise OptionError(f"expand must be True or False, got {expand!r}")
        expand = bool(expand)
    if jit:
        if expand:
            raise OptionError("jit=True needs expand=False: expanded C is unrolled and takes gcc minutes")
        if derivatives not in (None, "mx"):
            raise OptionError(f"jit=True compiles CasADi's own MX derivatives: derivatives must be 'mx', "
                              f"got {derivatives!r}")
        return "mx"
    if derivatives is None:
        if expand is None:
            return DEFAULT_DERIVATIVES
        return "expand" if expand else "mx"
    if expand is not None and expand != (derivatives == "expand"):
        raise OptionError(f"expand={expand} contradicts derivatives={derivatives!r}")
    return derivatives


def _point(spec: Any) -> float | None:
    """A point value from an initial/final spec, the midpoint of finite bounds, else None."""
    if spec is None:
        return None
    if isinstance(spec, tuple):
        lo, hi = spec
        if lo is not None and hi is not None:
            return 0.5 * (float(lo) + float(hi))
        return float(lo) if lo is not None else (float(hi) if hi is not None else None)
    return float(spec)


def _casadi_message(exc: BaseException) -> str:
    """The informative line of a CasADi error, without its source-file prefix."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    pick = next((ln for ln in lines if "Unknown option" in ln or "No such" in ln), None)
    if pick is None:
        pick = lines[-1] if lines else repr(exc)
    return re.sub(r"^\S*\.(cpp|hpp):\d+:\s*", "", pick)


def _ipopt_merged(linear_solver: str, user: Mapping[str, Any] | None) -> dict[str, Any]:
    return ipopt_options(linear_solver, user)
