"""Result types of the least-squares core: :class:`FitResult` and its parts.

Kept apart from the solver (:mod:`fcopt.fit.core`) and from the text report
(:mod:`fcopt.fit.report`): these are frozen records in lmfit's vocabulary, with read-only
mappings keyed by parameter name and read-only arrays, and a JSON-safe ``summary()``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fcopt.errors import SolverError

__all__ = ["FitResult", "Identifiability", "ResidualStatistics", "StudentizedResiduals", "MAX_SUMMARY_OUTLIERS"]

#: Outliers listed in a JSON summary (a large log with model error may flag thousands).
MAX_SUMMARY_OUTLIERS = 1000


@dataclass(frozen=True, eq=False)
class ResidualStatistics:
    """Statistics of the (weighted) residual vector at the optimum.

    Attributes
    ----------
    rms : float
        Root mean square, ``sqrt(chisqr / ndata)``.
    mean : float
        Mean residual (near zero for a model with an offset).
    sd : float
        Residual standard deviation ``sqrt(chisqr / nfree)`` (NIST's "Residual Standard
        Deviation"); nan when ``nfree == 0``.
    max_abs : float
        Largest absolute residual.
    index_max_abs : int
        Index of the largest absolute residual.
    durbin_watson : float
        ``sum(diff(r)²) / sum(r²)``: about 2 for independent residuals, well below 2 when
        neighbouring residuals are correlated (a model missing dynamics); nan if r = 0.
    """

    rms: float
    mean: float
    sd: float
    max_abs: float
    index_max_abs: int
    durbin_watson: float


@dataclass(frozen=True, eq=False)
class Identifiability:
    """Identifiability diagnostics from the column-scaled Jacobian at the optimum.

    Attributes
    ----------
    singular_values : numpy.ndarray
        Singular values of the Jacobian of the free parameters with every column scaled
        to unit norm (descending); scale-free, so comparable across parameters.
    condition_number : float
        Largest over smallest singular value (inf if the smallest is zero).
    rank : int
        Number of singular values above ``rcond`` times the largest.
    null_directions : tuple of mappings
        One mapping per lost rank: free-parameter name -> component (|component| >= 0.1)
        of the column-scaled direction along which the residuals do not change.
    correlated_pairs : tuple of (str, str, float)
        Pairs of free parameters with |correlation| > ``fcopt.fit.core.HIGH_CORRELATION``.
    explanation : str
        Readable summary of the above; empty when there is nothing to report.
    """

    singular_values: np.ndarray
    condition_number: float
    rank: int
    null_directions: tuple[Mapping[str, float], ...]
    correlated_pairs: tuple[tuple[str, str, float], ...]
    explanation: str

    @property
    def rank_deficient(self) -> bool:
        """True if the Jacobian has lost rank (some parameters are not determined)."""
        return self.rank < self.singular_values.size


@dataclass(frozen=True, eq=False)
class StudentizedResiduals:
    """Residuals scaled by their own standard deviations, from the hat matrix of the Jacobian.

    With the (IRLS-weighted) Jacobian J at the optimum, the leverage of observation i is
    ``h_i = H_ii``, ``H = J (JᵀJ)⁻¹ Jᵀ``; the residual standard deviation is
    ``s = sqrt(Σ w r² / nfree)`` (w = 1 for the linear loss, else the IRLS weights ρ′).

    Attributes
    ----------
    leverage : numpy.ndarray
        ``h_i`` in [0, 1]: how strongly observation i pulls the fit towards itself.
    internal : numpy.ndarray
        Internally studentised residuals ``r_i / (s sqrt(1 - h_i))``.
    external : numpy.ndarray
        Externally studentised residuals ``r_i / (s_(i) sqrt(1 - h_i))``, with ``s_(i)`` the
        residual standard deviation without observation i, ``s_(i)² = (nfree s² - w_i r_i² /
        (1 - h_i)) / (nfree - 1)``. For a model linear in its parameters and independent
        normal errors each is Student-t distributed with ``nfree - 1`` degrees of freedom.
        nan where ``h_i`` is 1 (an observation that alone determines a parameter) or s is 0.
    threshold : float
        Bonferroni limit of the outlier test: ``|external| > threshold`` has a probability of
        at most ``alpha`` (5 %) that *any* of the ``ndata`` observations exceeds it when none
        is an outlier, ``t.ppf(1 - alpha / (2 ndata), nfree - 1)``; nan when nfree < 2.
    outliers : tuple of int
        Indices of the observations beyond the threshold, largest ``|external|`` first.
    alpha : float
        Family-wise level of the test.
    """

    leverage: np.ndarray
    internal: np.ndarray
    external: np.ndarray
    threshold: float
    outliers: tuple[int, ...]
    alpha: float


@dataclass(frozen=True, eq=False)
class FitResult:
    """Outcome of a least-squares fit, in lmfit's vocabulary.

    Mappings are read-only and keyed by parameter name; arrays are read-only.

    Attributes
    ----------
    names : tuple of str
        All parameters, in the order of ``p0``.
    var_names : tuple of str
        Free (varied) parameters; the order of the rows and columns of ``covar``.
    fixed : tuple of str
        Parameters held at their start value.
    init_values, values : mapping of str to float
        Start values and fitted values (fixed ones equal their start value).
    stderr : mapping of str to float
        Standard errors; nan for fixed parameters and when the covariance is unavailable.
    ci95 : mapping of str to (float, float)
        95 % intervals ``value ± q·stderr``, q from Student's t with ``nfree`` degrees of
        freedom (the normal quantile when ``absolute_sigma``).
    covar : numpy.ndarray or None
        Covariance of the free parameters; None when the Jacobian is rank-deficient or
        the residual variance is undefined (``nfree == 0`` without ``absolute_sigma``).
    correl : mapping or None
        ``correl[a][b]`` correlation of free parameters a and b; None with ``covar``.
    chisqr : float
        Sum of squared (weighted) residuals.
    redchi : float
        ``chisqr / nfree`` (nan when nfree == 0).
    cost : float
        Objective minimised: ``0.5 f_scale² Σ rho((r/f_scale)²)`` (``chisqr/2`` for the
        linear loss), as scipy defines it.
    ndata, nvarys, nfree : int
        Number of residuals, of free parameters, and their difference.
    aic, bic : float
        Akaike and Bayesian information criteria as lmfit computes them,
        ``ndata·ln(chisqr/ndata) + 2·nvarys`` and ``... + ln(ndata)·nvarys``.
    residual : numpy.ndarray
        Residual vector at the optimum (``(model - y)/sigma`` for :func:`curve_fit`).
    best_fit : numpy.ndarray or None
        Model values at the optimum (:func:`curve_fit` only).
    residual_stats : ResidualStatistics
        Statistics of ``residual``.
    studentized : StudentizedResiduals
        Leverages and studentised residuals, with the observations an outlier test flags.
    identifiability : Identifiability
        Singular values, condition number, null-space directions, correlated pairs.
    unidentifiable : str or None
        Explanation naming the parameters that the data cannot determine, or None when
        the Jacobian has full rank.
    at_bounds : tuple of str
        Free parameters that end on a bound (their stderr is that of the unconstrained
        linearisation and should be read with care).
    beyond_bounds : mapping of str to float
        For each parameter of ``at_bounds``: by how many standard errors the optimum of the
        unconstrained linearisation (one Gauss-Newton step from the fitted point) lies
        beyond the bound. Within about ±2 the bound only clips noise (a true value at a
        physical limit ends on it in half of all noise draws); large when the data push
        the parameter against the bound. nan without a covariance.
    bounds : mapping of str to (float, float)
        Bounds of every parameter (±inf when unbounded).
    success : bool
        True when the solver converged; False otherwise (see ``message``).
    status : str
        Key of TERMINATION_MESSAGES.
    message : str
        Readable termination reason.
    nfev, njev : int
        Residual and Jacobian evaluations (trust region plus polish).
    nfev_nonfinite : int
        Residual evaluations that failed (CasADi raised, e.g. an integrator) or were not
        finite; trf rejected those trial points and shrank its trust region.
    polish_steps : int
        Gauss-Newton polish steps accepted after the trust-region solve.
    relative_offset : float
        Bates-Watts relative offset: projection of the residual on the tangent plane
        relative to its orthogonal part (each per degree of freedom). Below ~1e-3 the
        remaining error of the values is negligible against their standard errors; near
        1 only for residuals at the rounding floor. nan when undefined.
    loss : str
        Robust loss name (``"linear"`` for ordinary least squares).
    f_scale : float
        Residual scale of the robust loss.
    absolute_sigma : bool
        Whether the covariance was left unscaled by the residual variance.
    method : str
        Description of the algorithm that produced the result.
    """

    names: tuple[str, ...]
    var_names: tuple[str, ...]
    fixed: tuple[str, ...]
    init_values: Mapping[str, float]
    values: Mapping[str, float]
    stderr: Mapping[str, float]
    ci95: Mapping[str, tuple[float, float]]
    covar: np.ndarray | None
    correl: Mapping[str, Mapping[str, float]] | None
    chisqr: float
    redchi: float
    cost: float
    ndata: int
    nvarys: int
    nfree: int
    aic: float
    bic: float
    residual: np.ndarray
    best_fit: np.ndarray | None
    residual_stats: ResidualStatistics
    studentized: StudentizedResiduals
    identifiability: Identifiability
    unidentifiable: str | None
    at_bounds: tuple[str, ...]
    beyond_bounds: Mapping[str, float]
    bounds: Mapping[str, tuple[float, float]]
    success: bool
    status: str
    message: str
    nfev: int
    njev: int
    nfev_nonfinite: int
    polish_steps: int
    relative_offset: float
    loss: str
    f_scale: float
    absolute_sigma: bool
    method: str

    def raise_if_failed(self, *, allow_unidentifiable: bool = False) -> FitResult:
        """Raise SolverError if the fit failed (or is unidentifiable); else return self.

        Parameters
        ----------
        allow_unidentifiable : bool
            Accept a converged fit whose Jacobian is rank-deficient.
        """
        if not self.success:
            raise SolverError(f"least-squares fit failed: {self.message}")
        if self.unidentifiable is not None and not allow_unidentifiable:
            raise SolverError(f"least-squares fit is not identifiable: {self.unidentifiable}")
        return self

    def summary(self) -> dict[str, Any]:
        """JSON-safe dictionary of the result (non-finite numbers become None)."""
        params = {}
        for name in self.names:
            lo, hi = self.bounds[name]
            params[name] = {
                "value": _json_float(self.values[name]),
                "stderr": _json_float(self.stderr[name]),
                "ci95": [_json_float(v) for v in self.ci95[name]],
                "init_value": _json_float(self.init_values[name]),
                "fixed": name in self.fixed,
                "at_bound": name in self.at_bounds,
                "beyond_bound_z": _json_float(self.beyond_bounds.get(name, np.nan)),
                "bounds": [_json_float(lo), _json_float(hi)],
            }
        ident = self.identifiability
        return {
            "success": self.success,
            "status": self.status,
            "message": self.message,
            "method": self.method,
            "nfev": self.nfev,
            "njev": self.njev,
            "nfev_nonfinite": self.nfev_nonfinite,
            "polish_steps": self.polish_steps,
            "ndata": self.ndata,
            "nvarys": self.nvarys,
            "nfree": self.nfree,
            "chisqr": _json_float(self.chisqr),
            "redchi": _json_float(self.redchi),
            "cost": _json_float(self.cost),
            "aic": _json_float(self.aic),
            "bic": _json_float(self.bic),
            "relative_offset": _json_float(self.relative_offset),
            "loss": self.loss,
            "f_scale": self.f_scale,
            "absolute_sigma": self.absolute_sigma,
            "parameters": params,
            "var_names": list(self.var_names),
            "covar": None if self.covar is None else [[_json_float(v) for v in row] for row in self.covar],
            "correl": None
            if self.correl is None
            else {a: {b: _json_float(v) for b, v in row.items()} for a, row in self.correl.items()},
            "residual_stats": {
                k: (_json_float(v) if isinstance(v, float) else v)
                for k, v in vars(self.residual_stats).items()
            },
            "identifiability": {
                "singular_values": [_json_float(v) for v in ident.singular_values],
                "condition_number": _json_float(ident.condition_number),
                "rank": ident.rank,
                "null_directions": [{k: _json_float(v) for k, v in d.items()} for d in ident.null_directions],
                "correlated_pairs": [[a, b, _json_float(r)] for a, b, r in ident.correlated_pairs],
                "explanation": ident.explanation,
            },
            "unidentifiable": self.unidentifiable,
            "outliers": {
                "alpha": self.studentized.alpha,
                "threshold": _json_float(self.studentized.threshold),
                "count": len(self.studentized.outliers),
                # the largest first, at most MAX_SUMMARY_OUTLIERS of them
                "indices": list(self.studentized.outliers[:MAX_SUMMARY_OUTLIERS]),
                "external": [_json_float(self.studentized.external[i])
                             for i in self.studentized.outliers[:MAX_SUMMARY_OUTLIERS]],
                "leverage": [_json_float(self.studentized.leverage[i])
                             for i in self.studentized.outliers[:MAX_SUMMARY_OUTLIERS]],
            },
        }

    def fit_report(self, *, min_correl: float = 0.1, truth: Mapping[str, float] | None = None,
                   labels=None) -> str:
        """Readable multi-line report in the layout of lmfit's ``fit_report``.

        See :func:`fcopt.fit.report.fit_report` (``truth`` prints true values beside the
        fitted ones, for twin experiments; ``labels`` names the observations).
        """
        from fcopt.fit.report import fit_report

        return fit_report(self, min_correl=min_correl, truth=truth, labels=labels)



def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def frozen_array(a: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a

