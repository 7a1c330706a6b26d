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
   column-scaled Jacobian at the optimum (Huber's M-estimator covariance for a robust
   loss); a numerically rank-deficient Jacobian gives ``covar=None``, ``stderr=nan`` and a
   readable explanation naming the parameters of the null-space direction instead of
   meaningless numbers.
4. Leverages and studentised residuals from the same SVD, and a Bonferroni outlier test
   (:class:`fcopt.fit.result.StudentizedResiduals`).

:func:`curve_fit` traces the law on one observation and maps it over the rows, so a fit
costs time and memory in proportion to the data. The result types are in
:mod:`fcopt.fit.result`, the text report in :mod:`fcopt.fit.report`.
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
from fcopt.fit.result import FitResult, Identifiability, ResidualStatistics, frozen_array
from fcopt.fit.rowmap import RowMap
from fcopt.fit.statistics import HIGH_CORRELATION, LOSSES, column_scale, fit_statistics, irls_weights
from fcopt.fit.validation import EPS, Options, validate_data, validate_options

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

# Gauss-Newton polish: at trf's point the cost is flat to rounding; a converging step may
# raise the computed cost by rounding noise, which grows as eps*|y|/|r| for small-residual
# problems (measured up to ~1e-12 relative on Lanczos3). 1e-8 admits that noise, and a cost
# rise of 1e-8·chisqr moves parameters by ~1e-4·sqrt(nfree) standard errors at most.
_POLISH_COST_RISE = 1e-8
_POLISH_MAX_STEPS = 20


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


def _full_parameter_vector(opts: Options, p_free: Any) -> Any:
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


def _compile_residual(residual: Any, jac: Any, opts: Options) -> _Compiled:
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
        r_expr = residual(types.MappingProxyType(dict(zip(names, p_sym, strict=True))))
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


def _polish(
    ev: _Evaluator,
    p: np.ndarray,
    r: np.ndarray,
    J: np.ndarray,
    opts: Options,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Gauss-Newton (IRLS for robust losses) steps while they contract; see module doc."""
    cost = ev.cost(r)
    previous_step = np.inf
    steps = 0
    for _ in range(_POLISH_MAX_STEPS):
        sw = np.sqrt(irls_weights(r, opts.loss, opts.f_scale))
        scale = column_scale(J)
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
        if size < 4.0 * EPS:
            break
    return p, r, J, steps


def _solve(compiled: _Compiled, opts: Options) -> FitResult:
    names = opts.names
    free = opts.free
    var_names = tuple(n for n, f in zip(names, free, strict=True) if f)
    fixed_names = tuple(n for n, f in zip(names, free, strict=True) if not f)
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
    stats = fit_statistics(r, J, opts, var_names, m, active)

    t_quantile = (
        float(scipy.stats.norm.ppf(0.975))
        if opts.absolute_sigma
        else (float(scipy.stats.t.ppf(0.975, m - n_free)) if m > n_free else np.nan)
    )
    stderr = {}
    ci95 = {}
    for name, value in zip(names, map(float, values_all), strict=True):
        err = float(stats.stderr[var_names.index(name)]) if name in var_names else np.nan
        stderr[name] = err
        ci95[name] = (value - t_quantile * err, value + t_quantile * err)
    at_bounds = tuple(n for n, a in zip(var_names, active, strict=True) if a != 0)
    beyond = {}
    for i, (name, a) in enumerate(zip(var_names, active, strict=True)):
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
        init_values=types.MappingProxyType(dict(zip(names, map(float, opts.p0), strict=True))),
        values=types.MappingProxyType(dict(zip(names, map(float, values_all), strict=True))),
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
            {n: (float(a), float(b)) for n, a, b in zip(names, opts.lower, opts.upper, strict=True)}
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
    opts = validate_options(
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
    opts = validate_options(
        p0, bounds, fixed, loss, f_scale, absolute_sigma, ftol, xtol, gtol, max_nfev, polish, rcond, symbolic
    )
    x_arr, y_arr, sigma_arr = validate_data(x, y, sigma)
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
                 opts: Options) -> tuple[_Compiled, Callable[[np.ndarray], np.ndarray]]:
    """Residual and Jacobian of ``(law(x, p) - y) / sigma`` from a law traced on one row.

    The law is traced once on a single observation; the row and its gradient (exact AD) are
    evaluated over the data by :class:`fcopt.fit.rowmap.RowMap`. Neither the expression graph nor the time
    to build and differentiate it grows with n; evaluations cost time and memory in
    proportion to n. Returns the compiled residual and ``p_all -> model values``.
    """
    n = y_arr.size
    k = 1 if x_arr.ndim == 1 else x_arr.shape[1]
    sym = _sym_type(opts.symbolic)
    x_row = sym.sym("x", k)
    p_sym = [sym.sym(name) for name in opts.names]
    p_row = ca.vertcat(*p_sym)
    expr = _as_casadi(law(x_row.T, types.MappingProxyType(dict(zip(opts.names, p_sym, strict=True)))), sym, "law")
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
    values = RowMap(value_row, data, k, n, 1)
    grads = RowMap(grad_row, data, k, n, n_free)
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
