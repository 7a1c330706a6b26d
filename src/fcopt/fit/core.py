"""Generic weighted nonlinear least squares on CasADi expressions.

This layer knows nothing about the Flow Comparator. It fits named parameters of a law
written with CasADi operations (:func:`curve_fit`) or of a residual vector the caller
builds (:func:`least_squares`), with exact Jacobians by CasADi's algorithmic
differentiation, and returns a :class:`FitResult` in lmfit's vocabulary.

Algorithm (see docs/fit.md, "Least-squares core"):

1. scipy's trust-region reflective method (``method="trf"``) with the exact Jacobian,
   ``x_scale="jac"`` (Moré's scaling: the trust region is an ellipsoid in the metric of
   the Jacobian's column norms, so parameters of very different magnitude need no manual
   scaling) and tight tolerances (1e-15). The trust region is the globalisation; it is
   what brings the hard NIST StRD starts (MGH09, MGH10, BoxBOD, Bennett5, ...) home
   without per-problem tuning.
2. A Gauss-Newton polish (iteratively reweighted for robust losses) from trf's point.
   trf stops on its ``ftol`` test once the cost no longer changes in double precision,
   which leaves poorly determined parameters accurate to only ~6-7 digits; Gauss-Newton
   steps keep contracting beyond that and bring them to ~10 digits. A step is accepted
   only while the steps contract and the cost does not rise beyond rounding noise.
3. Covariance ``s² (JᵀJ)⁻¹`` from the singular value decomposition of the
   column-scaled Jacobian at the optimum; a numerically rank-deficient Jacobian gives
   ``covar=None``, ``stderr=nan`` and a readable explanation naming the parameters of the
   null-space direction instead of meaningless numbers.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

import casadi as ca
import numpy as np
import scipy.optimize
import scipy.stats

from fcopt.errors import InputError
from fcopt.fit.result import (
    FitResult,
    Identifiability,
    ResidualStatistics,
    StudentizedResiduals,
    frozen_array,
)

__all__ = [
    "HIGH_CORRELATION",
    "LOSSES",
    "TERMINATION_MESSAGES",
    "FitResult",
    "Identifiability",
    "ResidualStatistics",
    "curve_fit",
    "least_squares",
]

#: |correlation| above which a pair of parameters is reported as strongly correlated.
HIGH_CORRELATION = 0.99

#: Robust losses as in scipy.optimize.least_squares: name -> (rho(z), rho'(z)), z = (r/f_scale)².
LOSSES: Mapping[str, tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]]
LOSSES = types.MappingProxyType(
    {
        "linear": (lambda z: z, lambda z: np.ones_like(z)),
        "soft_l1": (lambda z: 2.0 * (np.sqrt(1.0 + z) - 1.0), lambda z: 1.0 / np.sqrt(1.0 + z)),
        "huber": (
            lambda z: np.where(z <= 1.0, z, 2.0 * np.sqrt(np.maximum(z, 1.0)) - 1.0),
            lambda z: np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0))),
        ),
        "cauchy": (lambda z: np.log1p(z), lambda z: 1.0 / (1.0 + z)),
        "arctan": (lambda z: np.arctan(z), lambda z: 1.0 / (1.0 + z * z)),
    }
)

# Second derivatives rho''(z) of the losses (Huber's covariance needs psi' = rho' + 2 z rho'').
_RHO2: Mapping[str, Callable[[np.ndarray], np.ndarray]] = types.MappingProxyType(
    {
        "linear": lambda z: np.zeros_like(z),
        "soft_l1": lambda z: -0.5 * (1.0 + z) ** -1.5,
        "huber": lambda z: np.where(z <= 1.0, 0.0, -0.5 * np.maximum(z, 1.0) ** -1.5),
        "cauchy": lambda z: -1.0 / (1.0 + z) ** 2,
        "arctan": lambda z: -2.0 * z / (1.0 + z * z) ** 2,
    }
)

#: Termination reasons: FitResult.status -> message. Statuses starting "converged" succeed.
TERMINATION_MESSAGES: Mapping[str, str] = types.MappingProxyType(
    {
        "converged_gtol": "converged: the scaled gradient fell below gtol",
        "converged_ftol": "converged: the relative reduction of the cost fell below ftol",
        "converged_xtol": "converged: the relative step fell below xtol",
        "converged_ftol_xtol": "converged: both the ftol and the xtol tests are satisfied",
        "max_nfev": "not converged: the maximum number of residual evaluations was reached",
        "nonfinite_jacobian": "failed: the Jacobian is not finite at the final point",
        "solver_error": "failed: the trust-region solver stopped with an error",
    }
)
_SCIPY_STATUS = {
    0: "max_nfev",
    1: "converged_gtol",
    2: "converged_ftol",
    3: "converged_xtol",
    4: "converged_ftol_xtol",
}

_EPS = float(np.finfo(float).eps)
# Gauss-Newton polish: at trf's point the cost is flat to rounding; a converging step may
# raise the computed cost by rounding noise, which grows as eps*|y|/|r| for small-residual
# problems (measured up to ~1e-12 relative on Lanczos3). 1e-8 admits that noise, and a cost
# rise of 1e-8·chisqr moves parameters by ~1e-4·sqrt(nfree) standard errors at most.
_POLISH_COST_RISE = 1e-8
_POLISH_MAX_STEPS = 20


# --------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Options:
    """Validated solver settings shared by both entry points."""

    names: tuple[str, ...]
    p0: np.ndarray
    free: np.ndarray  # bool mask over names
    lower: np.ndarray
    upper: np.ndarray
    loss: str
    f_scale: float
    absolute_sigma: bool
    ftol: float
    xtol: float
    gtol: float
    max_nfev: int
    polish: bool
    rcond: float
    symbolic: str


def _validate_options(
    p0: Any,
    bounds: Any,
    fixed: Any,
    loss: Any,
    f_scale: Any,
    absolute_sigma: Any,
    ftol: Any,
    xtol: Any,
    gtol: Any,
    max_nfev: Any,
    polish: Any,
    rcond: Any,
    symbolic: Any,
) -> _Options:
    if not isinstance(p0, Mapping) or len(p0) == 0:
        raise InputError("p0: expected a non-empty mapping of parameter names to start values")
    names = tuple(p0)
    for name in names:
        if not isinstance(name, str) or not name:
            raise InputError(f"p0: parameter names must be non-empty strings, got {name!r}")
    try:
        start = np.array([float(p0[n]) for n in names])
    except (TypeError, ValueError) as exc:
        raise InputError(f"p0: start values must be real numbers ({exc})") from None
    if not np.all(np.isfinite(start)):
        bad = [n for n, v in zip(names, start) if not math.isfinite(v)]
        raise InputError(f"p0: start values must be finite, not for {', '.join(bad)}")

    if isinstance(fixed, str):
        fixed = (fixed,)
    try:
        fixed_names = tuple(fixed)
    except TypeError:
        raise InputError("fixed: expected an iterable of parameter names") from None
    unknown = [n for n in fixed_names if n not in p0]
    if unknown:
        raise InputError(f"fixed: unknown parameter name(s) {', '.join(map(repr, unknown))}")
    free = np.array([n not in fixed_names for n in names])
    if not free.any():
        raise InputError("fixed: every parameter is fixed; nothing to fit")

    lower = np.full(len(names), -np.inf)
    upper = np.full(len(names), np.inf)
    if bounds is not None:
        if not isinstance(bounds, Mapping):
            raise InputError("bounds: expected a mapping of parameter names to (lo, hi)")
        for name, pair in bounds.items():
            if name not in p0:
                raise InputError(f"bounds: unknown parameter name {name!r}")
            try:
                lo, hi = (float(v) for v in pair)
            except (TypeError, ValueError):
                raise InputError(f"bounds: {name!r} needs a pair (lo, hi) of numbers, got {pair!r}") from None
            if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                raise InputError(f"bounds: {name!r} needs lo < hi, got ({lo}, {hi})")
            i = names.index(name)
            if not lo <= start[i] <= hi:
                raise InputError(f"p0: {name!r} = {start[i]} lies outside its bounds ({lo}, {hi})")
            lower[i], upper[i] = lo, hi

    if not isinstance(loss, str) or loss not in LOSSES:
        raise InputError(f"loss: expected one of {', '.join(LOSSES)}, got {loss!r}")
    f_scale = _positive_float("f_scale", f_scale)
    if not isinstance(absolute_sigma, bool):
        raise InputError(f"absolute_sigma: expected True or False, got {absolute_sigma!r}")
    if not isinstance(polish, bool):
        raise InputError(f"polish: expected True or False, got {polish!r}")
    tols = {}
    for key, value in (("ftol", ftol), ("xtol", xtol), ("gtol", gtol)):
        tols[key] = _positive_float(key, value)
        if tols[key] < _EPS:
            raise InputError(f"{key}: must be at least machine epsilon ({_EPS:.3g}), got {tols[key]}")
    n_free = int(free.sum())
    if max_nfev is None:
        # Bennett5 from NIST start 1 needs ~1400 evaluations for 3 parameters.
        max_nfev = 1000 * n_free
    elif isinstance(max_nfev, bool) or not isinstance(max_nfev, (int, np.integer)) or max_nfev < 1:
        raise InputError(f"max_nfev: expected a positive integer, got {max_nfev!r}")
    rcond = _positive_float("rcond", rcond)
    if rcond >= 1.0:
        raise InputError(f"rcond: expected a value in (0, 1), got {rcond}")
    if symbolic not in ("SX", "MX"):
        raise InputError(f"symbolic: expected 'SX' or 'MX', got {symbolic!r}")
    return _Options(
        names=names,
        p0=start,
        free=free,
        lower=lower,
        upper=upper,
        loss=loss,
        f_scale=f_scale,
        absolute_sigma=absolute_sigma,
        max_nfev=int(max_nfev),
        polish=polish,
        rcond=rcond,
        symbolic=symbolic,
        **tols,
    )


def _positive_float(key: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{key}: expected a positive number, got {value!r}") from None
    if not (math.isfinite(out) and out > 0.0):
        raise InputError(f"{key}: expected a positive finite number, got {value!r}")
    return out


# --------------------------------------------------------------------------------------
# Symbolic set-up: one CasADi function for r(p_free), one for J(p_free)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Compiled:
    residual: Callable[[np.ndarray], np.ndarray]  # p_free -> r, shape (m,)
    jacobian: Callable[[np.ndarray], np.ndarray]  # p_free -> dr/dp_free, shape (m, n_free)
    ndata: int


def _numeric(f: ca.Function, shape: Callable[[np.ndarray], tuple[int, ...]]) -> Callable[[np.ndarray], np.ndarray]:
    """A CasADi Function of one vector as a numpy callable (CasADi errors stay RuntimeError)."""

    def call(p: np.ndarray) -> np.ndarray:
        return f(p).full().reshape(shape(p), order="F")

    return call


def _sym_type(kind: str) -> type:
    return ca.SX if kind == "SX" else ca.MX


def _full_parameter_vector(opts: _Options, p_free: Any) -> Any:
    """p_all = A·p_free + c: free entries from the symbol, fixed ones constant."""
    free_idx = np.flatnonzero(opts.free)
    n_all, n_free = len(opts.names), free_idx.size
    select = ca.DM(ca.Sparsity.triplet(n_all, n_free, free_idx.tolist(), list(range(n_free))), 1.0)
    constant = np.where(opts.free, 0.0, opts.p0)
    return ca.mtimes(select, p_free) + ca.DM(constant)


def _call_residual(residual: ca.Function, p_all: Any, names: tuple[str, ...]) -> Any:
    """Call a user Function with either one vector input or one scalar input per name."""
    n_all = len(names)
    if residual.n_out() != 1:
        raise InputError(f"residual: the Function must have exactly one output, it has {residual.n_out()}")
    if residual.n_in() == 1 and residual.numel_in(0) == n_all:
        return residual(ca.reshape(p_all, residual.size_in(0)))
    if residual.n_in() == n_all and set(residual.name_in()) == set(names):
        if any(residual.numel_in(i) != 1 for i in range(n_all)):
            raise InputError("residual: a Function with one input per parameter needs scalar inputs")
        args = {name: p_all[i] for i, name in enumerate(names)}
        return residual.call(args)[residual.name_out(0)]
    raise InputError(
        f"residual: expected a Function of one vector of {n_all} parameters (in the order of p0) "
        f"or of scalar inputs named {', '.join(names)}; got inputs {residual.name_in()}"
    )


def _compile_residual(residual: Any, jac: Any, opts: _Options) -> _Compiled:
    names = opts.names
    n_free = int(opts.free.sum())
    if isinstance(residual, ca.Function):
        kind = "SX" if residual.is_a("SXFunction") else "MX"
        sym = _sym_type(kind)
        p_free = sym.sym("p_free", n_free)
        p_all = _full_parameter_vector(opts, p_free)
        r = _call_residual(residual, p_all, names)
    elif callable(residual):
        sym = _sym_type(opts.symbolic)
        p_sym = [sym.sym(name) for name in names]
        r_expr = residual(types.MappingProxyType(dict(zip(names, p_sym))))
        r_expr = _as_casadi(r_expr, sym, "residual")
        r_fun = ca.Function("residual", [ca.vertcat(*p_sym)], [r_expr])
        p_free = sym.sym("p_free", n_free)
        r = r_fun(_full_parameter_vector(opts, p_free))
    else:
        raise InputError(f"residual: expected a casadi.Function or a callable, got {type(residual).__name__}")
    r = ca.vec(r)
    m = r.numel()
    if m == 0:
        raise InputError("residual: the residual vector is empty")
    if jac is None:
        J = ca.jacobian(r, p_free)
    elif isinstance(jac, ca.Function):
        if jac.n_in() != 1 or jac.numel_in(0) != len(names) or jac.n_out() != 1:
            raise InputError(
                f"jac: expected a Function of one vector of {len(names)} parameters with one output"
            )
        J_all = jac(ca.reshape(_full_parameter_vector(opts, p_free), jac.size_in(0)))
        if J_all.shape != (m, len(names)):
            raise InputError(f"jac: returned shape {J_all.shape}, expected ({m}, {len(names)})")
        J = J_all[:, np.flatnonzero(opts.free).tolist()]
    else:
        raise InputError(f"jac: expected a casadi.Function or None, got {type(jac).__name__}")
    r_fun = ca.Function("fit_residual", [p_free], [ca.densify(r)])
    j_fun = ca.Function("fit_jacobian", [p_free], [ca.densify(J)])
    return _Compiled(
        residual=_numeric(r_fun, lambda p: (m,)),
        jacobian=_numeric(j_fun, lambda p: (m, p.size)),
        ndata=m,
    )


def _as_casadi(expr: Any, sym: type, who: str) -> Any:
    if isinstance(expr, (ca.SX, ca.MX, ca.DM)):
        return expr
    if isinstance(expr, (int, float, np.floating, np.integer)):
        return sym(float(expr))
    raise InputError(f"{who}: must return a CasADi expression, got {type(expr).__name__}")


# --------------------------------------------------------------------------------------
# Numerical solve
# --------------------------------------------------------------------------------------


class _Evaluator:
    """Numeric r(p) and J(p) with evaluation counts; remembers the best finite point."""

    def __init__(self, compiled: _Compiled, rho: Callable[[np.ndarray], np.ndarray], f_scale: float) -> None:
        self._c = compiled
        self._rho = rho
        self._f_scale = f_scale
        self.nfev = 0
        self.njev = 0
        self.nonfinite = 0
        self.best_p: np.ndarray | None = None
        self.best_cost = np.inf

    def cost(self, r: np.ndarray) -> float:
        z = (r / self._f_scale) ** 2
        return float(0.5 * self._f_scale**2 * np.sum(self._rho(z)))

    def residual(self, p: np.ndarray, *, guarded: bool = True) -> np.ndarray:
        self.nfev += 1
        try:
            r = self._c.residual(p)
        except RuntimeError:
            # CasADi raises when an evaluation fails inside (e.g. an integrator on a
            # trial point far from the data); a non-finite residual makes trf shrink its
            # trust region instead of aborting the fit.
            if not guarded:
                raise
            self.nonfinite += 1
            return np.full(self._c.ndata, np.nan)
        if not np.all(np.isfinite(r)):
            self.nonfinite += 1
        else:
            c = self.cost(r)
            if c < self.best_cost:
                self.best_cost, self.best_p = c, np.array(p, dtype=float)
        return r

    def jacobian(self, p: np.ndarray, *, guarded: bool = True) -> np.ndarray:
        self.njev += 1
        try:
            return self._c.jacobian(p)
        except RuntimeError:
            if not guarded:
                raise
            return np.full((self._c.ndata, p.size), np.nan)


def _irls_weights(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """rho'((r/f_scale)²): the weights of iteratively reweighted least squares."""
    return LOSSES[loss][1]((r / f_scale) ** 2)


def _column_scale(J: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(J, axis=0)
    return np.where(norms > 0.0, norms, 1.0)


def _polish(
    ev: _Evaluator,
    p: np.ndarray,
    r: np.ndarray,
    J: np.ndarray,
    opts: _Options,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Gauss-Newton (IRLS for robust losses) steps while they contract; see module doc."""
    cost = ev.cost(r)
    previous_step = np.inf
    steps = 0
    for _ in range(_POLISH_MAX_STEPS):
        sw = np.sqrt(_irls_weights(r, opts.loss, opts.f_scale))
        scale = _column_scale(J)
        dz = np.linalg.lstsq((sw[:, None] * J) / scale, -sw * r, rcond=opts.rcond)[0]
        dp = dz / scale
        size = float(np.linalg.norm(dp / np.maximum(np.abs(p), np.finfo(float).tiny)))
        if not np.all(np.isfinite(dp)) or size >= previous_step:
            break
        p_new = p + dp
        if np.any(p_new < lo) or np.any(p_new > hi):
            break
        r_new = ev.residual(p_new)
        cost_new = ev.cost(r_new) if np.all(np.isfinite(r_new)) else np.inf
        if not cost_new <= cost * (1.0 + _POLISH_COST_RISE):
            break
        J_new = ev.jacobian(p_new)
        if not np.all(np.isfinite(J_new)):
            break
        p, r, J, cost, previous_step = p_new, r_new, J_new, cost_new, size
        steps += 1
        if size < 4.0 * _EPS:
            break
    return p, r, J, steps


def _solve(compiled: _Compiled, opts: _Options) -> FitResult:
    names = opts.names
    free = opts.free
    var_names = tuple(n for n, f in zip(names, free) if f)
    fixed_names = tuple(n for n, f in zip(names, free) if not f)
    n_free = len(var_names)
    m = compiled.ndata
    if m < n_free:
        raise InputError(f"residual: {m} residuals are fewer than the {n_free} free parameters")

    ev = _Evaluator(compiled, LOSSES[opts.loss][0], opts.f_scale)
    x0 = opts.p0[free]
    lo, hi = opts.lower[free], opts.upper[free]
    # Validate at the start, where a failure is the user's input and not a trial step.
    try:
        r0 = ev.residual(x0, guarded=False)
        J0 = ev.jacobian(x0, guarded=False)
    except RuntimeError as exc:
        reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise InputError(f"p0: evaluating the residual at the start values failed: {reason}") from None
    if not np.all(np.isfinite(r0)):
        bad = np.flatnonzero(~np.isfinite(r0))[:5].tolist()
        raise InputError(f"p0: the residual is not finite at the start values (entries {bad})")
    if not np.all(np.isfinite(J0)):
        raise InputError("p0: the Jacobian is not finite at the start values")

    status = "solver_error"
    active = np.zeros(n_free, dtype=int)
    p = x0
    solver_note = ""
    # trf evaluates trial points far outside the data's range; overflow there is expected
    # and handled by shrinking the trust region, so numpy's warnings are silenced here.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        try:
            sol = scipy.optimize.least_squares(
                ev.residual,
                x0,
                jac=ev.jacobian,
                bounds=(lo, hi),
                method="trf",
                x_scale="jac",
                loss=opts.loss,
                f_scale=opts.f_scale,
                ftol=opts.ftol,
                xtol=opts.xtol,
                gtol=opts.gtol,
                max_nfev=opts.max_nfev,
            )
        except (ValueError, np.linalg.LinAlgError) as exc:
            solver_note = f" ({exc})"
            p = ev.best_p if ev.best_p is not None else x0
        else:
            status = _SCIPY_STATUS.get(sol.status, "solver_error")
            p = np.array(sol.x, dtype=float)
            active = np.asarray(sol.active_mask, dtype=int)

        r = ev.residual(p)
        J = ev.jacobian(p)
        steps = 0
        if opts.polish and status.startswith("converged") and not active.any() and np.all(np.isfinite(J)):
            p, r, J, steps = _polish(ev, p, r, J, opts, lo, hi)

    if status.startswith("converged") and not np.all(np.isfinite(J)):
        status = "nonfinite_jacobian"
    success = status.startswith("converged") and bool(np.all(np.isfinite(r)))
    message = TERMINATION_MESSAGES[status] + solver_note

    values_all = opts.p0.copy()
    values_all[free] = p
    stats = _statistics(r, J, opts, var_names, m, active)

    t_quantile = (
        float(scipy.stats.norm.ppf(0.975))
        if opts.absolute_sigma
        else (float(scipy.stats.t.ppf(0.975, m - n_free)) if m > n_free else np.nan)
    )
    stderr = {}
    ci95 = {}
    for name, value in zip(names, map(float, values_all)):
        err = float(stats.stderr[var_names.index(name)]) if name in var_names else np.nan
        stderr[name] = err
        ci95[name] = (value - t_quantile * err, value + t_quantile * err)
    at_bounds = tuple(n for n, a in zip(var_names, active) if a != 0)
    beyond = {}
    for i, (name, a) in enumerate(zip(var_names, active)):
        if a == 0:
            continue
        # active = -1: on the lower bound, +1: on the upper bound; positive z = beyond it
        bound = lo[i] if a < 0 else hi[i]
        unconstrained = p[i] + stats.gauss_newton_step[i]
        beyond[name] = float(-a * (bound - unconstrained) / stats.stderr[i]) if stats.stderr[i] > 0 else np.nan

    chisqr = float(r @ r)
    nfree = m - n_free
    neg2_log_likelihood = m * math.log(max(chisqr, np.finfo(float).tiny) / m)
    absr = np.abs(r)
    i_max = int(np.argmax(absr))
    residual_stats = ResidualStatistics(
        rms=math.sqrt(chisqr / m),
        mean=float(np.mean(r)),
        sd=math.sqrt(chisqr / nfree) if nfree > 0 else np.nan,
        max_abs=float(absr[i_max]),
        index_max_abs=i_max,
        durbin_watson=float(np.sum(np.diff(r) ** 2) / chisqr) if chisqr > 0.0 else np.nan,
    )
    return FitResult(
        names=names,
        var_names=var_names,
        fixed=fixed_names,
        init_values=types.MappingProxyType(dict(zip(names, map(float, opts.p0)))),
        values=types.MappingProxyType(dict(zip(names, map(float, values_all)))),
        stderr=types.MappingProxyType(stderr),
        ci95=types.MappingProxyType(ci95),
        covar=None if stats.covar is None else frozen_array(stats.covar),
        correl=stats.correl,
        chisqr=chisqr,
        redchi=chisqr / nfree if nfree > 0 else np.nan,
        cost=ev.cost(r),
        ndata=m,
        nvarys=n_free,
        nfree=nfree,
        aic=neg2_log_likelihood + 2.0 * n_free,
        bic=neg2_log_likelihood + math.log(m) * n_free,
        residual=frozen_array(r),
        best_fit=None,
        residual_stats=residual_stats,
        studentized=stats.studentized,
        identifiability=stats.identifiability,
        unidentifiable=stats.unidentifiable,
        at_bounds=at_bounds,
        beyond_bounds=types.MappingProxyType(beyond),
        bounds=types.MappingProxyType(
            {n: (float(a), float(b)) for n, a, b in zip(names, opts.lower, opts.upper)}
        ),
        success=success,
        status=status,
        message=message,
        nfev=ev.nfev,
        njev=ev.njev,
        nfev_nonfinite=ev.nonfinite,
        polish_steps=steps,
        relative_offset=stats.relative_offset,
        loss=opts.loss,
        f_scale=opts.f_scale,
        absolute_sigma=opts.absolute_sigma,
        method="trf(x_scale='jac')"
        + ((" + IRLS polish" if opts.loss != "linear" else " + Gauss-Newton polish") if opts.polish else ""),
    )


#: Family-wise level of the outlier test on the externally studentised residuals.
OUTLIER_ALPHA = 0.05


@dataclass(frozen=True, eq=False)
class _Statistics:
    """What the SVD of the scaled Jacobian at the optimum gives (see :func:`_statistics`).

    stderr : standard errors of the free parameters (nan without a covariance).
    covar, correl : covariance and correlations of the free parameters, or None.
    identifiability : singular values, rank, null directions, correlated pairs.
    relative_offset : Bates-Watts relative offset (nan when undefined).
    unidentifiable : the rank-deficiency sentence, or None at full rank.
    gauss_newton_step : the unconstrained (IRLS-)Gauss-Newton step from the optimum
        (zeros without full rank); it locates the unconstrained optimum at an active bound.
    studentized : leverages and studentised residuals.
    """

    stderr: np.ndarray
    covar: np.ndarray | None
    correl: Mapping[str, Mapping[str, float]] | None
    identifiability: Identifiability
    relative_offset: float
    unidentifiable: str | None
    gauss_newton_step: np.ndarray
    studentized: StudentizedResiduals


def _studentized(r: np.ndarray, e: np.ndarray, leverage: np.ndarray, nfree: int, m: int) -> StudentizedResiduals:
    """Internally and externally studentised residuals and the Bonferroni outlier test.

    ``e`` carries the residual scale, ``s² = Σ e² / nfree``: the residuals themselves for
    least squares (then ``s_(i)`` is the exact leave-one-out standard deviation of a model
    linear in its parameters), the scaled ψ of a robust loss, whose outliers add at most
    ~f_scale² each. The numerator is the plain residual r_i for every loss: a robust loss
    shrinks an outlier's share of the fit, not its distance from it.
    """
    nan = np.full(m, np.nan)
    if nfree <= 0:
        return StudentizedResiduals(frozen_array(leverage), frozen_array(nan), frozen_array(nan), np.nan, (),
                                    OUTLIER_ALPHA)
    e2 = e * e
    s2 = float(np.sum(e2) / nfree)
    one_minus_h = 1.0 - leverage
    with np.errstate(invalid="ignore", divide="ignore"):
        # h = 1 (an observation that alone determines a parameter) has no studentised residual
        ok = one_minus_h > 1e-10
        safe = np.where(ok, one_minus_h, 1.0)
        internal = np.where(ok, r / np.sqrt(s2 * safe), np.nan)
        if nfree > 1:
            s2_del = (nfree * s2 - e2 / safe) / (nfree - 1)
            # s2_del <= 0: the observation holds (nearly) all of the residual sum of squares,
            # an outlier beyond any finite limit
            external = np.where(s2_del > 0.0, r / np.sqrt(np.where(s2_del > 0.0, s2_del, 1.0) * safe),
                                np.sign(r) * np.inf)
            external = np.where(ok & (r != 0.0), external, np.where(ok, 0.0, np.nan))
        else:
            external = nan
    if s2 == 0.0:
        internal = external = nan
    if nfree > 1:
        threshold = float(scipy.stats.t.isf(OUTLIER_ALPHA / (2.0 * m), nfree - 1))
        mag = np.abs(np.nan_to_num(external, nan=0.0, posinf=np.inf, neginf=np.inf))
        flagged = np.flatnonzero(mag > threshold)
        outliers = tuple(int(i) for i in flagged[np.argsort(-mag[flagged], kind="stable")])
    else:
        threshold, outliers = np.nan, ()
    return StudentizedResiduals(frozen_array(leverage), frozen_array(internal), frozen_array(external), threshold,
                                outliers, OUTLIER_ALPHA)


def _statistics(r: np.ndarray, J: np.ndarray, opts: _Options, var_names: tuple[str, ...], m: int,
                active: np.ndarray | None = None) -> _Statistics:
    """Covariance, correlations, identifiability and leverages from the SVD of the scaled Jacobian.

    ``active`` marks free parameters on a bound (trf's active mask): they do not move
    with the data to first order, so the leverages come from the other columns.
    """
    n_free = len(var_names)
    nan_err = np.full(n_free, np.nan)
    nfree = m - n_free
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        ident = Identifiability(
            singular_values=frozen_array(np.full(n_free, np.nan)),
            condition_number=np.nan,
            rank=0,
            null_directions=(),
            correlated_pairs=(),
            explanation="the Jacobian or residual is not finite at the final point",
        )
        nan_m = np.full(m, np.nan)
        studentized = StudentizedResiduals(frozen_array(nan_m), frozen_array(nan_m), frozen_array(nan_m), np.nan, (),
                                           OUTLIER_ALPHA)
        return _Statistics(nan_err, None, None, ident, np.nan, None, np.zeros(n_free), studentized)

    w = _irls_weights(r, opts.loss, opts.f_scale)
    Jw = np.sqrt(w)[:, None] * J
    scale = _column_scale(Jw)
    U, S, Vt = np.linalg.svd(Jw / scale, full_matrices=False)
    rank = int(np.sum(S > opts.rcond * S[0])) if S[0] > 0.0 else 0
    condition = float(S[0] / S[-1]) if S[-1] > 0.0 else np.inf

    null_directions = []
    parts = []
    if rank < n_free:
        for v in Vt[rank:]:
            v = v * np.sign(v[np.argmax(np.abs(v))])  # largest component positive
            comp = {n: float(c) for n, c in zip(var_names, v) if abs(c) >= 0.1}
            null_directions.append(types.MappingProxyType(comp))
        dirs = "; ".join(" ".join(f"{c:+.3f}·{n}" for n, c in d.items()) for d in null_directions)
        involved = sorted({n for d in null_directions for n in d}, key=var_names.index)
        if len(involved) == 1:
            what = f"the residuals do not depend on {involved[0]}"
        else:
            what = f"the data cannot separate {', '.join(involved)}"
        parts.append(
            f"rank-deficient Jacobian (rank {rank} of {n_free}, scaled condition number "
            f"{condition:.3g}): {what}; the residuals do not change along the column-scaled "
            f"direction(s) {dirs}. Fix or reparameterise one of them."
        )

    # The residual scale and the design of the covariance and the leverages. Least squares:
    # e = r and J. A robust loss: Huber's covariance of an M-estimator, K² Σψ²/nfree /
    # (mean ψ')² (JᵀJ)⁻¹ with ψ = ρ'(z) r, its scale carried by e = ψ / mean ψ'; the IRLS
    # form s²(JᵀWJ)⁻¹, s² = Σ w r²/nfree, lets one gross outlier inflate s² by f_scale |r|
    # (soft_l1, huber) and is the fallback only where mean ψ' <= 0 (redescending losses
    # with most points beyond f_scale) or with absolute_sigma.
    huber = False
    e, design, design_scale, k2 = np.sqrt(w) * r, Jw, scale, 1.0
    if opts.loss != "linear" and not opts.absolute_sigma:
        z = (r / opts.f_scale) ** 2
        dpsi = w + 2.0 * z * _RHO2[opts.loss](z)
        dpsi_mean = float(np.mean(dpsi))
        if dpsi_mean > 0.0:
            huber = True
            k2 = (1.0 + (n_free / m) * float(np.var(dpsi)) / dpsi_mean**2) ** 2
            e, design, design_scale = w * r / dpsi_mean, J, _column_scale(J)
    if huber:
        Uh, Sh, Vth = np.linalg.svd(design / design_scale, full_matrices=False)
        rank_h = int(np.sum(Sh > opts.rcond * Sh[0])) if Sh[0] > 0.0 else 0
    else:
        Uh, Sh, Vth, rank_h = U, S, Vt, rank

    covar = None
    correl = None
    stderr = nan_err
    correlated: list[tuple[str, str, float]] = []
    if rank == n_free and rank_h == n_free and (opts.absolute_sigma or nfree > 0):
        s2 = 1.0 if opts.absolute_sigma else k2 * float(e @ e) / nfree
        Vs = Vth.T / Sh
        covar = s2 * (Vs @ Vs.T) / np.outer(design_scale, design_scale)
        stderr = np.sqrt(np.diag(covar))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.clip(covar / np.outer(stderr, stderr), -1.0, 1.0)
        np.fill_diagonal(corr, 1.0)
        correl = types.MappingProxyType(
            {
                a: types.MappingProxyType({b: float(corr[i, j]) for j, b in enumerate(var_names) if j != i})
                for i, a in enumerate(var_names)
            }
        )
        for i in range(n_free):
            for j in range(i + 1, n_free):
                if abs(corr[i, j]) > HIGH_CORRELATION:
                    correlated.append((var_names[i], var_names[j], float(corr[i, j])))
        if correlated:
            parts.append(
                "strongly correlated (|r| > "
                f"{HIGH_CORRELATION}): "
                + ", ".join(f"{a}/{b} ({c:+.5f})" for a, b, c in correlated)
                + "; their standard errors are inflated by each other"
            )
    elif rank == n_free:
        parts.append("no residual degrees of freedom (ndata == nvarys): the covariance is undefined")

    # Bates-Watts relative offset: tangent-plane part of r over its orthogonal part.
    Ur = U[:, :rank]
    rw = np.sqrt(w) * r
    tangent = Ur.T @ rw
    normal2 = max(float(rw @ rw - tangent @ tangent), 0.0)
    offset = (
        math.sqrt(float(tangent @ tangent) / max(rank, 1)) / math.sqrt(normal2 / nfree)
        if nfree > 0 and normal2 > 0.0
        else np.nan
    )
    # Unconstrained (IRLS-)Gauss-Newton step: J dp = -r in the weighted, column-scaled metric.
    step = -(Vt[:rank].T @ (tangent / S[:rank])) / scale if rank == n_free else np.zeros(n_free)
    # Leverage: diagonal of the hat matrix U Uᵀ of the design (scale-free), from the columns
    # of the parameters that are not held by a bound.
    moving = np.ones(n_free, dtype=bool) if active is None else np.asarray(active) == 0
    if moving.all():
        leverage, n_moving = np.einsum("ij,ij->i", Uh[:, :rank_h], Uh[:, :rank_h]), rank_h
    elif moving.any():
        Um, Sm, _ = np.linalg.svd(design[:, moving] / design_scale[moving], full_matrices=False)
        n_moving = int(np.sum(Sm > opts.rcond * Sm[0])) if Sm[0] > 0.0 else 0
        leverage = np.einsum("ij,ij->i", Um[:, :n_moving], Um[:, :n_moving])
    else:
        leverage, n_moving = np.zeros(m), 0
    ident = Identifiability(
        singular_values=frozen_array(S),
        condition_number=condition,
        rank=rank,
        null_directions=tuple(null_directions),
        correlated_pairs=tuple(correlated),
        explanation=" ".join(parts),
    )
    return _Statistics(stderr, covar, correl, ident, offset, parts[0] if rank < n_free else None, step,
                       _studentized(r, e, leverage, m - n_moving, m))


# --------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------


def least_squares(
    residual: ca.Function | Callable[[Mapping[str, Any]], Any],
    p0: Mapping[str, float],
    *,
    jac: ca.Function | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    fixed: Iterable[str] = (),
    loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "linear",
    f_scale: float = 1.0,
    absolute_sigma: bool = False,
    ftol: float = 1e-15,
    xtol: float = 1e-15,
    gtol: float = 1e-15,
    max_nfev: int | None = None,
    polish: bool = True,
    rcond: float = 1e-10,
    symbolic: Literal["SX", "MX"] = "SX",
) -> FitResult:
    """Minimise ``sum(rho(r(p)²))`` over named parameters; r is built by the caller.

    Parameters
    ----------
    residual : casadi.Function or callable
        Either a CasADi Function with one vector input (all parameters in the order of
        ``p0``) or one scalar input per parameter (named as in ``p0``), and one output:
        the residual vector (any shape; flattened column-major). Or a callable that
        receives a mapping of parameter names to CasADi symbols and returns the residual
        expression (traced once). Residuals should already be weighted (divided by their
        standard deviations).
    p0 : mapping of str to float
        Start values; their keys name the parameters.
    jac : casadi.Function, optional
        Jacobian ``p -> dr/dp`` (ndata x len(p0)); by default CasADi's AD of ``residual``.
    bounds : mapping of str to (float, float), optional
        Bounds of some parameters (use ±numpy.inf for one-sided); p0 must lie inside.
    fixed : iterable of str
        Parameters held at their p0 value.
    loss : str
        "linear" (least squares) or a robust loss as in scipy: "soft_l1", "huber",
        "cauchy", "arctan".
    f_scale : float
        Residual size where the robust loss starts to flatten.
    absolute_sigma : bool
        If True, the residuals are taken as normalised by their true standard deviations
        and the covariance is not scaled by the residual variance ``chisqr / nfree``.
    ftol, xtol, gtol : float
        Termination tolerances of scipy's trf (>= machine epsilon).
    max_nfev : int, optional
        Budget of residual evaluations for trf (default 1000 per free parameter).
    polish : bool
        Refine trf's point by Gauss-Newton steps (module doc); off leaves trf's point.
    rcond : float
        Singular values of the column-scaled Jacobian below ``rcond`` times the largest
        count as zero (rank deficiency).
    symbolic : {"SX", "MX"}
        Symbol type for a callable ``residual`` (MX if it calls MX-only Functions such
        as integrators). A ``casadi.Function`` uses its own type.

    Returns
    -------
    FitResult
        ``success`` tells whether trf converged; ``raise_if_failed()`` turns failure into
        a SolverError.

    Raises
    ------
    InputError
        For invalid arguments, with a one-line message naming the argument.
    """
    opts = _validate_options(
        p0, bounds, fixed, loss, f_scale, absolute_sigma, ftol, xtol, gtol, max_nfev, polish, rcond, symbolic
    )
    compiled = _compile_residual(residual, jac, opts)
    return _solve(compiled, opts)


def curve_fit(
    law: Callable[[Any, Mapping[str, Any]], Any],
    x: Any,
    y: Any,
    p0: Mapping[str, float],
    *,
    sigma: Any = None,
    absolute_sigma: bool = False,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    fixed: Iterable[str] = (),
    loss: Literal["linear", "soft_l1", "huber", "cauchy", "arctan"] = "linear",
    f_scale: float = 1.0,
    ftol: float = 1e-15,
    xtol: float = 1e-15,
    gtol: float = 1e-15,
    max_nfev: int | None = None,
    polish: bool = True,
    rcond: float = 1e-10,
    symbolic: Literal["SX", "MX"] = "SX",
) -> FitResult:
    """Fit ``y ≈ law(x, p)`` by weighted nonlinear least squares, in the spirit of scipy's.

    Parameters
    ----------
    law : callable
        ``law(x, p)`` written with CasADi operations, traced once: ``x`` is a CasADi
        symbol of shape (n, 1) for 1-D data or (n, k) for k independent variables
        (column ``x[:, j]`` is variable j), and ``p`` maps parameter names to scalar
        symbols. It returns n model values (any shape with n entries) or a scalar,
        which is broadcast. Use ``casadi.if_else`` rather than Python ``if`` on symbols.
    x : array_like
        Independent variable(s), shape (n,) or (n, k): one row per observation.
    y : array_like
        Observations, shape (n,).
    p0 : mapping of str to float
        Start values; their keys name the parameters.
    sigma : float or array_like, optional
        Standard deviations of y (scalar or shape (n,)); the residuals are
        ``(law(x, p) - y) / sigma``. Default 1.
    absolute_sigma : bool
        If True, sigma are true standard deviations: covariance ``(JᵀJ)⁻¹`` unscaled.
        If False (default), it is scaled by ``chisqr / nfree`` (sigma are relative).
    bounds, fixed, loss, f_scale, ftol, xtol, gtol, max_nfev, polish, rcond, symbolic
        As in :func:`least_squares`.

    Returns
    -------
    FitResult
        With ``best_fit`` (the model at the optimum) and ``residual`` (weighted).

    Raises
    ------
    InputError
        For invalid arguments, with a one-line message naming the argument.
    """
    opts = _validate_options(
        p0, bounds, fixed, loss, f_scale, absolute_sigma, ftol, xtol, gtol, max_nfev, polish, rcond, symbolic
    )
    x_arr, y_arr, sigma_arr = _validate_data(x, y, sigma)
    n = y_arr.size
    n_free = int(opts.free.sum())
    if n < n_free:
        raise InputError(f"y: {n} observations are fewer than the {n_free} free parameters")
    compiled, model = _compile_law(law, x_arr, y_arr, sigma_arr, opts)
    result = _solve(compiled, opts)

    p_best = np.array([result.values[name] for name in opts.names])
    best_fit = model(p_best)
    return replace(result, best_fit=frozen_array(best_fit))


def _compile_law(law: Callable, x_arr: np.ndarray, y_arr: np.ndarray, sigma_arr: np.ndarray,
                 opts: _Options) -> tuple[_Compiled, Callable[[np.ndarray], np.ndarray]]:
    """Residual and Jacobian of ``(law(x, p) - y) / sigma`` from a law traced on one row.

    The law is traced once on a single observation; the row and its gradient (exact AD) are
    evaluated over the data by :class:`_RowMap`. Neither the expression graph nor the time
    to build and differentiate it grows with n; evaluations cost time and memory in
    proportion to n. Returns the compiled residual and ``p_all -> model values``.
    """
    n = y_arr.size
    k = 1 if x_arr.ndim == 1 else x_arr.shape[1]
    sym = _sym_type(opts.symbolic)
    x_row = sym.sym("x", k)
    p_sym = [sym.sym(name) for name in opts.names]
    p_row = ca.vertcat(*p_sym)
    expr = _as_casadi(law(x_row.T, types.MappingProxyType(dict(zip(opts.names, p_sym)))), sym, "law")
    if expr.numel() != 1:
        raise InputError(f"law: returned shape {expr.shape} for one observation (x of shape (1, {k})), expected "
                         f"one value per observation: the law is traced on a single row")
    free = opts.free
    n_free = int(free.sum())
    # dense outputs: the buffer interface writes nonzeros only
    value_row = ca.Function("law_row", [x_row, p_row], [ca.densify(expr)])
    grad_row = ca.Function("law_gradient_row", [x_row, p_row],
                           [ca.densify(ca.jacobian(expr, p_row)[:, np.flatnonzero(free).tolist()].T)])
    data = np.ravel(x_arr.reshape(n, k), order="C")   # row after row = (k x n) column-major
    values = _RowMap(value_row, data, k, n, 1)
    grads = _RowMap(grad_row, data, k, n, n_free)
    inv_sigma = 1.0 / sigma_arr
    fixed_values = np.where(free, 0.0, opts.p0)

    def p_all(p_free: np.ndarray) -> np.ndarray:
        out = fixed_values.copy()
        out[free] = p_free
        return out

    compiled = _Compiled(
        residual=lambda p: (values(p_all(p)) - y_arr) * inv_sigma,
        jacobian=lambda p: grads(p_all(p)).reshape(n, n_free) * inv_sigma[:, None],
        ndata=n,
    )
    return compiled, values


class _RowMap:
    """Evaluate a Function of (one observation, parameters) over every observation.

    The row Function is mapped over chunks of ``chunk`` rows; for SX laws a chunk is one
    SX Function (the row inlined ``chunk`` times), which amortises the per-call cost of a
    map (~100 ns per call against ~25 ns per row of a small law). Data and results are
    bound to CasADi through its buffer interface (no conversion to and from DM).
    """

    #: SX nodes of one chunk: large enough to amortise the map's call overhead, small
    #: enough that building it stays a few milliseconds.
    CHUNK_NODES = 50_000
    MAX_CHUNK = 1024

    def __init__(self, row: ca.Function, data: np.ndarray, k: int, n: int, n_out: int) -> None:
        self._n, self._k, self._n_out = n, k, n_out
        self._data = np.ascontiguousarray(data, dtype=float)
        chunk = 1
        if row.is_a("SXFunction"):
            chunk = int(np.clip(self.CHUNK_NODES // max(row.n_nodes(), 1), 1, self.MAX_CHUNK))
        chunk = min(chunk, n)
        self._pieces = []              # (first row, rows, mapped Function)
        full, rest = divmod(n, chunk)
        block = self._block(row, chunk) if chunk > 1 else row
        if full:
            self._pieces.append((0, full * chunk, block.map("law_map", "serial", full, [1], [])))
        if rest:
            tail = self._block(row, rest) if rest > 1 else row
            self._pieces.append((full * chunk, rest, tail.map("law_map_tail", "serial", 1, [1], [])))
        # buffers bound to the data once; the memoryviews must live as long as the buffers
        self._p = np.zeros(row.size1_in(1))
        self._buffers = []
        for first, rows, fn in self._pieces:
            buf, trigger = fn.buffer()
            views = (memoryview(self._data[first * k:(first + rows) * k]), memoryview(self._p))
            buf.set_arg(0, views[0])
            buf.set_arg(1, views[1])
            self._buffers.append((first, rows, buf, trigger, views))

    @staticmethod
    def _block(row: ca.Function, rows: int) -> ca.Function:
        x = ca.SX.sym("x", row.size1_in(0), rows)
        p = ca.SX.sym("p", row.size1_in(1))
        return ca.Function("law_block", [x, p], [ca.densify(row.map(rows)(x, p))])

    def __call__(self, p_all: np.ndarray) -> np.ndarray:
        """Row results for parameters ``p_all``: shape (n * n_out,), row after row."""
        self._p[:] = p_all
        out = np.empty(self._n * self._n_out)
        for first, rows, buf, trigger, _ in self._buffers:
            view = memoryview(out[first * self._n_out:(first + rows) * self._n_out])
            buf.set_res(0, view)
            trigger()
            if buf.ret() != 0:
                raise RuntimeError("evaluating the law failed")
        return out


def _validate_data(x: Any, y: Any, sigma: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        y_arr = np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        raise InputError("y: expected an array of numbers") from None
    if y_arr.ndim != 1 or y_arr.size == 0:
        raise InputError(f"y: expected a non-empty 1-D array, got shape {y_arr.shape}")
    n = y_arr.size
    try:
        x_arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InputError("x: expected an array of numbers") from None
    if x_arr.ndim not in (1, 2) or x_arr.shape[0] != n:
        hint = " (one row per observation: transpose x?)" if x_arr.ndim == 2 and x_arr.shape[1] == n else ""
        raise InputError(f"x: expected shape ({n},) or ({n}, k) to match y, got {x_arr.shape}{hint}")
    bad_rows = ~np.isfinite(x_arr.reshape(n, -1)).all(axis=1)
    if bad_rows.any():
        raise InputError(f"x: contains NaN or inf (first at row {int(np.argmax(bad_rows))})")
    if not np.all(np.isfinite(y_arr)):
        raise InputError(f"y: contains NaN or inf (first at index {int(np.argmax(~np.isfinite(y_arr)))})")
    if sigma is None:
        sigma_arr = np.ones(n)
    else:
        try:
            sigma_arr = np.asarray(sigma, dtype=float)
        except (TypeError, ValueError):
            raise InputError("sigma: expected a number or an array of numbers") from None
        if sigma_arr.ndim == 0:
            sigma_arr = np.full(n, float(sigma_arr))
        if sigma_arr.shape != (n,):
            raise InputError(f"sigma: expected a scalar or shape ({n},), got {sigma_arr.shape}")
        good = np.isfinite(sigma_arr) & (sigma_arr > 0.0)
        if not good.all():
            raise InputError(f"sigma: must be finite and > 0 (first bad at index {int(np.argmax(~good))})")
    return x_arr, y_arr, sigma_arr
