"""What the Jacobian at the optimum says about a fit: covariance, identifiability, leverages.

From one SVD of the column-scaled (IRLS-weighted) Jacobian: the covariance of the free
parameters (least squares, or Huber's M-estimator covariance for a robust loss), their
correlations, the rank and null directions of an unidentifiable fit, the Bates-Watts
relative offset, the unconstrained Gauss-Newton step (how far beyond an active bound the
data push), and the leverages and studentised residuals with a Bonferroni outlier test.
Used by the solver (:mod:`fcopt.fit.core`); knows nothing of how the optimum was found.
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import scipy.stats

from fcopt.fit.result import Identifiability, StudentizedResiduals, frozen_array

__all__ = ["HIGH_CORRELATION", "LOSSES", "OUTLIER_ALPHA", "FitStatistics", "fit_statistics",
           "studentized_residuals"]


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
RHO2: Mapping[str, Callable[[np.ndarray], np.ndarray]] = types.MappingProxyType(
    {
        "linear": lambda z: np.zeros_like(z),
        "soft_l1": lambda z: -0.5 * (1.0 + z) ** -1.5,
        "huber": lambda z: np.where(z <= 1.0, 0.0, -0.5 * np.maximum(z, 1.0) ** -1.5),
        "cauchy": lambda z: -1.0 / (1.0 + z) ** 2,
        "arctan": lambda z: -2.0 * z / (1.0 + z * z) ** 2,
    }
)

def irls_weights(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """rho'((r/f_scale)²): the weights of iteratively reweighted least squares."""
    return LOSSES[loss][1]((r / f_scale) ** 2)


def column_scale(J: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(J, axis=0)
    return np.where(norms > 0.0, norms, 1.0)


#: Family-wise level of the outlier test on the externally studentised residuals.
OUTLIER_ALPHA = 0.05


@dataclass(frozen=True, eq=False)
class FitStatistics:
    """What the SVD of the scaled Jacobian at the optimum gives (see :func:`fit_statistics`).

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


def studentized_residuals(r: np.ndarray, e: np.ndarray, leverage: np.ndarray, nfree: int,
                          m: int) -> StudentizedResiduals:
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


def fit_statistics(r: np.ndarray, J: np.ndarray, opts, var_names: tuple[str, ...], m: int,
                   active: np.ndarray | None = None) -> FitStatistics:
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
        return FitStatistics(nan_err, None, None, ident, np.nan, None, np.zeros(n_free), studentized)

    w = irls_weights(r, opts.loss, opts.f_scale)
    Jw = np.sqrt(w)[:, None] * J
    scale = column_scale(Jw)
    U, S, Vt = np.linalg.svd(Jw / scale, full_matrices=False)
    rank = int(np.sum(S > opts.rcond * S[0])) if S[0] > 0.0 else 0
    condition = float(S[0] / S[-1]) if S[-1] > 0.0 else np.inf

    null_directions = []
    parts = []
    if rank < n_free:
        for v in Vt[rank:]:
            v = v * np.sign(v[np.argmax(np.abs(v))])  # largest component positive
            comp = {n: float(c) for n, c in zip(var_names, v, strict=True) if abs(c) >= 0.1}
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
        dpsi = w + 2.0 * z * RHO2[opts.loss](z)
        dpsi_mean = float(np.mean(dpsi))
        if dpsi_mean > 0.0:
            huber = True
            k2 = (1.0 + (n_free / m) * float(np.var(dpsi)) / dpsi_mean**2) ** 2
            e, design, design_scale = w * r / dpsi_mean, J, column_scale(J)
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
    return FitStatistics(stderr, covar, correl, ident, offset, parts[0] if rank < n_free else None, step,
                       studentized_residuals(r, e, leverage, m - n_moving, m))


