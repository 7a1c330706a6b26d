"""Parametric sensitivity of an NLP optimum: the envelope theorem and the KKT system.

At a solution ``w*(p)`` of the scaled NLP of a :class:`~fcopt.ocp.transcription.Transcription`,
``min f(w, p)`` subject to ``g_lo <= g(w, p) <= g_hi`` and ``w_lo <= w <= w_hi`` with ``p`` the
runtime parameters (rig coefficients, initial states):

- **Envelope theorem.** ``dJ*/dp = dL/dp`` at the solution's multipliers, with the Lagrangian
  ``L = f + lam_g' g + lam_x' w`` (bounds do not depend on ``p``). CasADi returns ``-dL/dp`` as
  ``lam_p``. No second derivatives, no linear solve.
- **Primal sensitivity.** Differentiating the KKT conditions with the active set held,
  ``[H A'; A -delta I] [dw; dlam] = -[L_wp; g_p]`` (``H`` the Hessian of the Lagrangian, ``A``
  the Jacobian of the equality and active rows over the variables off their bounds, ``delta``
  a tiny regularisation) gives ``dw*/dp``, and with it the derivative of any other quantity
  ``q(w, p)`` at the optimum, e.g. a duration when the objective also carries a penalty.

Both hold where the optimum moves smoothly with ``p``: linear independence of the active
constraints' gradients (LICQ: unique multipliers) and strict complementarity (no inequality
with both a small multiplier and a small slack: the active set does not change). Both are
checked and reported (:class:`SensitivityConditions`); the second-order condition shows as a
nonsingular KKT matrix with a small residual of the sensitivity solve.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from fcopt.errors import InputError
from fcopt.ocp.model import Symbols
from fcopt.ocp.solution import Solution

#: An inequality whose multiplier and slack (scaled) are within this factor of each other is
#: weakly active: at an interior-point solution slack x multiplier is about the final barrier
#: parameter mu, so both are then within about a factor 10 of sqrt(mu), and neither decides
#: whether the row is active.
DEGENERACY_RATIO = 100.0
#: LICQ is taken to fail when the smallest singular value of the active Jacobian is below this
#: fraction of the largest (the square root of the rounding level: the check squares A).
LICQ_RCOND = 1e-8
#: Regularisation of the KKT system's (2, 2) block, relative to the active Jacobian's largest
#: squared singular value: small against every nonzero singular value it is meant to keep. On
#: the prototype-116 optimum 1e-12 moved dT*/dp by 11 %, 1e-15 by 0.05 %; 1e-18 and 1e-21 agree
#: to 1e-6 and with central differences of re-solves.
KKT_REGULARISATION = 1e-18
#: Smallest singular values of the active Jacobian examined for a rank deficiency.
RANK_PROBE = 40


@dataclass(frozen=True)
class InequalityRow:
    """One inequality (constraint row or variable bound) at the solution, scaled."""

    label: str
    slack: float
    multiplier: float

    def to_dict(self) -> dict:
        return {"label": self.label, "slack": self.slack, "multiplier": self.multiplier}


@dataclass(frozen=True)
class SensitivityConditions:
    """What the parametric sensitivity needs, checked at the solution.

    Attributes
    ----------
    converged : IPOPT reported success.
    n_equality, n_inequality : equality rows; inequality rows and bounds of free variables.
    n_active : inequalities taken as active (multiplier above slack).
    weakly_active : inequalities with multiplier and slack within :data:`DEGENERACY_RATIO` of
        each other (the worst first, at most ``n_report``); ``n_weakly_active`` counts them.
    strict_complementarity : no weakly active inequality.
    smallest_active_multiplier, smallest_inactive_slack : how clearly the active set is decided.
    n_active_rows, n_free_variables : size of the active Jacobian (rows over free columns).
    sigma_min, sigma_max : its extreme singular values; ``rank_deficiency`` counts those below
        ``LICQ_RCOND sigma_max``; ``licq`` when there are none.
    kkt_residual : relative residual of the linearised active rows after the sensitivity solve
        (inf when the KKT matrix is singular): small also without LICQ when the dependent
        active rows are consistent.
    envelope_mismatch : largest difference of dJ*/dp by the envelope theorem and by the primal
        sensitivity, over the largest |dJ*/dp|: the two are independent routes.
    """

    converged: bool
    n_equality: int
    n_inequality: int
    n_active: int
    n_weakly_active: int
    weakly_active: tuple[InequalityRow, ...]
    strict_complementarity: bool
    smallest_active_multiplier: float
    smallest_inactive_slack: float
    n_active_rows: int
    n_free_variables: int
    sigma_min: float
    sigma_max: float
    rank_deficiency: int
    licq: bool
    kkt_residual: float
    envelope_mismatch: float

    @property
    def ok(self) -> bool:
        """Every condition holds."""
        return self.converged and self.strict_complementarity and self.licq and self.kkt_residual < 1e-6

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "weakly_active"}
        d["weakly_active"] = [r.to_dict() for r in self.weakly_active]
        d["ok"] = self.ok
        d["degeneracy_ratio"] = DEGENERACY_RATIO
        d["licq_rcond"] = LICQ_RCOND
        return d


@dataclass(frozen=True, eq=False)
class ParametricSensitivity:
    """Derivatives of an NLP optimum with respect to its runtime parameters.

    Attributes
    ----------
    names : runtime parameter names (``Transcription.runtime_names``), the order of ``p``.
    p : their values.
    objective : J* (the problem's own units and sign).
    objective_gradient : dJ*/dp by the envelope theorem (from ``lam_p``).
    objective_gradient_kkt : dJ*/dp through the primal sensitivity (a cross-check).
    values : each requested quantity at the optimum.
    gradients : d q*/dp of each requested quantity, through the primal sensitivity.
    conditions : the checks of :class:`SensitivityConditions`.
    dw_dp : dw*/dp of the scaled NLP variables (n_w x n_p).
    """

    names: tuple[str, ...]
    p: np.ndarray
    objective: float
    objective_gradient: np.ndarray
    objective_gradient_kkt: np.ndarray
    values: Mapping[str, float]
    gradients: Mapping[str, np.ndarray]
    conditions: SensitivityConditions
    dw_dp: np.ndarray = field(repr=False)


def _csc(m: ca.DM, shape: tuple[int, int] | None = None) -> sp.csc_matrix:
    """A CasADi sparse DM as a SciPy CSC matrix."""
    r, c = m.sparsity().get_triplet()
    return sp.csc_matrix((np.asarray(m.nonzeros(), dtype=float), (r, c)), shape=shape or m.shape)


def _sides(value: np.ndarray, lower: np.ndarray, upper: np.ndarray, lam: np.ndarray):
    """Slack to the bound the multiplier points at (positive: upper, CasADi's sign)."""
    to_lo, to_hi = value - lower, upper - value
    slack = np.where(lam > 0, to_hi, np.where(lam < 0, to_lo, np.minimum(to_lo, to_hi)))
    return np.abs(slack)


def _active_jacobian_rank(a: sp.csc_matrix) -> tuple[float, float, int]:
    """(sigma_min, sigma_max, rank deficiency) of the active Jacobian (rows: constraints).

    The singular values are those of the Gram matrix ``A A'`` (eigenvalues, square-rooted): all
    of them for a small matrix, else the largest and the :data:`RANK_PROBE` smallest by
    shift-invert Lanczos on ``A A' + eps I`` (a sparse factorisation; the small shift keeps it
    factorisable when A is rank-deficient). The deficiency counts singular values below
    ``LICQ_RCOND x sigma_max`` (of those examined: a lower bound for a large matrix).
    """
    m = a.shape[0]
    if m == 0:
        return float("inf"), float("inf"), 0
    gram = (a @ a.T).tocsc()
    if m <= 1500:
        ev = np.sqrt(np.maximum(np.linalg.eigvalsh(gram.toarray()), 0.0))
    else:
        top = spla.eigsh(gram, k=1, which="LA", return_eigenvectors=False, tol=1e-8)
        shift = -1e-14 * float(top[0])
        try:
            low = spla.eigsh(gram, k=min(RANK_PROBE, m - 2), sigma=shift, which="LM", return_eigenvectors=False,
                             tol=1e-10)
        except spla.ArpackNoConvergence as exc:   # the converged ones still bound the deficiency
            low = exc.eigenvalues
        ev = np.sqrt(np.maximum(np.r_[low, top], 0.0))
    smax = float(ev.max())
    return float(ev.min()), smax, int(np.sum(ev < LICQ_RCOND * smax))


def parametric_sensitivity(
    transcription: Any, solution: Solution, quantities: Mapping[str, Callable[[Symbols], Any]] | None = None,
    *, n_report: int = 10,
) -> ParametricSensitivity:
    """Derivatives of the optimum ``solution`` of ``transcription`` with respect to its runtime
    parameters.

    Parameters
    ----------
    transcription : the built :class:`~fcopt.ocp.transcription.Transcription` that solved it.
    solution : its solution (with ``lam_p``).
    quantities : further quantities q (callables of :class:`~fcopt.ocp.model.Symbols`, like
        an objective), whose derivatives at the optimum are wanted.
    n_report : weakly active inequalities listed (the worst first).
    """
    tr = transcription
    if solution.lam_p is None:
        raise InputError("parametric_sensitivity: the solution carries no lam_p")
    w, p, lam_g, lam_x = (np.asarray(a, dtype=float) for a in (solution.x, solution.p, solution.lam_g,
                                                                 solution.lam_x))
    scale = float(tr.ocp.objective_scale)
    solver = tr.solver
    n_w, n_p, n_g = w.size, p.size, lam_g.size

    # -- envelope theorem -------------------------------------------------------------------
    envelope = -scale * np.asarray(solution.lam_p, dtype=float).ravel()

    # -- active set and strict complementarity ---------------------------------------------
    c, v = solution.constraints, solution.variables
    eq_g = c.lower == c.upper
    ineq_g = ~eq_g
    s_g = _sides(solution.g, c.lower, c.upper, lam_g)
    fixed_w = v.lower == v.upper
    free_bounds = ~fixed_w & (np.isfinite(v.lower) | np.isfinite(v.upper))
    s_w = _sides(w, v.lower, v.upper, lam_x)
    tiny = np.finfo(float).tiny

    def classify(slack, lam, mask):
        with np.errstate(over="ignore", divide="ignore"):
            r = np.abs(lam) / np.maximum(slack, tiny)
        active = mask & (r >= 1.0)
        weak = mask & (r > 1.0 / DEGENERACY_RATIO) & (r < DEGENERACY_RATIO)
        return active, weak, r

    act_g, weak_g, r_g = classify(s_g, lam_g, ineq_g)
    act_w, weak_w, r_w = classify(s_w, lam_x, free_bounds)
    weak_rows = [(abs(np.log(r_g[i])), f"{c.label(int(i))}", s_g[i], lam_g[i]) for i in np.flatnonzero(weak_g)]
    weak_rows += [(abs(np.log(r_w[i])), f"variable {v.label(int(i))}", s_w[i], lam_x[i])
                  for i in np.flatnonzero(weak_w)]
    weak_rows.sort(key=lambda t: t[0])
    weakly = tuple(InequalityRow(lbl, float(s), float(m)) for _, lbl, s, m in weak_rows[:n_report])
    act_mult = np.r_[np.abs(lam_g[act_g]), np.abs(lam_x[act_w])]
    inact_slack = np.r_[s_g[ineq_g & ~act_g], s_w[free_bounds & ~act_w]]

    # -- derivatives at the solution ----------------------------------------------------------
    xs, ps, lgs = ca.MX.sym("x", n_w), ca.MX.sym("p", n_p), ca.MX.sym("lam_g", n_g)
    grad = solver.get_function("nlp_grad")            # (x, p, lam_f, lam_g) -> (f, g, dL/dx, dL/dp)
    gx = grad(xs, ps, 1.0, lgs)[2]
    gfun = solver.get_function("nlp_g")(xs, ps)
    ffun = solver.get_function("nlp_f")(xs, ps)
    mixed = ca.Function("sens_mixed", [xs, ps, lgs], [ca.jacobian(gx, ps), ca.jacobian(gfun, ps),
                                                       ca.jacobian(ffun, xs), ca.jacobian(ffun, ps)])
    l_wp, g_p, f_w, f_p = mixed(w, p, lam_g)
    l_wp, g_p = np.asarray(ca.densify(l_wp)), np.asarray(ca.densify(g_p))
    f_w, f_p = np.asarray(ca.densify(f_w)).ravel(), np.asarray(ca.densify(f_p)).ravel()
    jac = _csc(solver.get_function("nlp_jac_g")(w, p)[1], (n_g, n_w))
    triu = _csc(solver.get_function("nlp_hess_l")(w, p, 1.0, lam_g), (n_w, n_w))
    hess = (triu + sp.triu(triu, 1).T).tocsc()

    # -- primal sensitivity on the active set ---------------------------------------------------
    rows = np.flatnonzero(eq_g | act_g)
    free = np.flatnonzero(~(fixed_w | act_w))
    a = jac[rows][:, free].tocsc()
    h = hess[free][:, free]
    sig_min, sig_max, deficiency = _active_jacobian_rank(a)
    # [H A'; A -delta I]: with LICQ, delta -> 0 is the exact KKT system; without it (dependent
    # active rows, e.g. a path constraint at more nodes of a boundary arc than the arc has
    # controls) the small delta picks the least-squares multipliers, and the residual of the
    # active rows below tells whether the dependent rows are consistent
    delta = KKT_REGULARISATION * max(sig_max, 1.0) ** 2
    kkt = sp.bmat([[h, a.T], [a, -delta * sp.identity(rows.size)]], format="csc")
    rhs = -np.vstack([l_wp[free], g_p[rows]])
    dw = np.zeros((n_w, n_p))
    try:
        step = spla.splu(kkt).solve(rhs)
        if not np.all(np.isfinite(step)):
            raise RuntimeError("non-finite solution")
        dw[free] = step[:free.size]
        # the linearised active rows must hold: A dw + g_p = 0
        resid = float(np.linalg.norm(a @ step[:free.size] + g_p[rows])
                      / max(np.linalg.norm(g_p[rows]) + np.linalg.norm(l_wp[free]), tiny))
    except RuntimeError:   # SuperLU: "Factor is exactly singular"
        resid = float("inf")
    kkt_gradient = scale * (f_w @ dw + f_p)
    big = max(float(np.max(np.abs(envelope))) if envelope.size else 0.0, tiny)
    mismatch = float(np.max(np.abs(kkt_gradient - envelope)) / big) if envelope.size else 0.0

    values, gradients = {}, {}
    sym = Symbols(tr)
    for name, q in (quantities or {}).items():
        expr = ca.MX(q(sym))
        if expr.numel() != 1:
            raise InputError(f"quantity {name!r} must be scalar, got shape {expr.shape}")
        fq = ca.Function("sens_q", [tr.nlp_variables, tr.nlp_parameters],
                         [expr, ca.jacobian(expr, tr.nlp_variables), ca.jacobian(expr, tr.nlp_parameters)])
        qv, q_w, q_p = fq(w, p)
        values[name] = float(qv)
        gradients[name] = np.asarray(ca.densify(q_w)).ravel() @ dw + np.asarray(ca.densify(q_p)).ravel()

    cond = SensitivityConditions(
        converged=bool(solution.stats.success), n_equality=int(eq_g.sum() + fixed_w.sum()),
        n_inequality=int(ineq_g.sum() + free_bounds.sum()), n_active=int(act_g.sum() + act_w.sum()),
        n_weakly_active=len(weak_rows), weakly_active=weakly, strict_complementarity=not weak_rows,
        smallest_active_multiplier=float(act_mult.min()) if act_mult.size else float("inf"),
        smallest_inactive_slack=float(inact_slack.min()) if inact_slack.size else float("inf"),
        n_active_rows=int(rows.size), n_free_variables=int(free.size), sigma_min=sig_min, sigma_max=sig_max,
        rank_deficiency=deficiency, licq=bool(deficiency == 0),
        kkt_residual=resid, envelope_mismatch=mismatch)
    return ParametricSensitivity(
        names=tuple(tr.runtime_names), p=p.copy(), objective=float(solution.objective),
        objective_gradient=envelope, objective_gradient_kkt=kkt_gradient,
        values=MappingProxyType(values), gradients=MappingProxyType(gradients), conditions=cond, dw_dp=dw)


__all__ = ["DEGENERACY_RATIO", "KKT_REGULARISATION", "LICQ_RCOND", "RANK_PROBE", "InequalityRow", "ParametricSensitivity", "SensitivityConditions",
           "parametric_sensitivity"]
