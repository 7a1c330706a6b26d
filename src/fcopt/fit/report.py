"""Text report of a :class:`fcopt.fit.result.FitResult`, in the layout of lmfit's ``fit_report``.

Only reads the result; the solver is :mod:`fcopt.fit.core`. With ``truth`` (the values a
synthetic log was made with) every variable line also shows the true value and the error
of the fit in standard errors, ``z = (fitted - truth) / stderr``, the figure a twin
experiment is judged by.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

__all__ = ["fit_report", "studentized_text", "MAX_LISTED_OUTLIERS"]

#: Outliers listed one by one in a report; the rest are counted.
MAX_LISTED_OUTLIERS = 10


def studentized_text(t: float) -> str:
    """A studentised residual for a message: ``+4.21``, or ``-∞`` for an observation that
    holds nearly the whole residual sum of squares."""
    if math.isinf(t):
        return "+∞" if t > 0 else "-∞"
    return f"{t:+.3g}"


def fit_report(result, *, min_correl: float = 0.1, truth: Mapping[str, float] | None = None,
               labels: Callable[[int], str] | None = None) -> str:
    """Readable multi-line report of a fit.

    Parameters
    ----------
    result : FitResult
        The fit.
    min_correl : float
        Correlations with smaller magnitude are left out.
    truth : mapping of str to float, optional
        True values of some parameters (by name); printed beside the fitted ones with
        ``z = (fitted - truth) / stderr`` and the relative error. Names that are not
        parameters of the fit are ignored.
    labels : callable, optional
        Name of observation i in the outlier list (e.g. the file and row of a log);
        default ``observation i``.
    """
    truth = dict(truth or {})
    lines = [
        "[[Fit Statistics]]",
        f"    # fitting method   = {result.method}",
        f"    # loss             = {result.loss} (f_scale = {result.f_scale:g})",
        f"    # function evals   = {result.nfev} (Jacobian evals = {result.njev})",
        f"    # data points      = {result.ndata}",
        f"    # variables        = {result.nvarys}",
        f"    chi-square         = {result.chisqr:.10g}",
        f"    reduced chi-square = {result.redchi:.10g}",
        f"    Akaike info crit   = {result.aic:.10g}",
        f"    Bayesian info crit = {result.bic:.10g}",
        f"    success            = {result.success}: {result.message}",
        "[[Variables]]",
    ]
    width = max(len(n) for n in result.names)
    for name in result.names:
        value = result.values[name]
        head = f"    {name + ':':<{width + 1}} {value: .10g}"
        if name in result.fixed:
            lines.append(f"{head} (fixed)" + _truth_text(name, value, math.nan, truth))
            continue
        err = result.stderr[name]
        if math.isfinite(err):
            # A percentage is only informative for values not close to zero.
            rel = f" ({abs(err / value):.2%})" if abs(err) < 10.0 * abs(value) else ""
            lo, hi = result.ci95[name]
            text = f"{head} +/- {err:.6g}{rel} 95%: [{lo:.8g}, {hi:.8g}]"
        else:
            text = f"{head} +/- (not available)"
        text += f" (init = {result.init_values[name]:.8g})"
        if name in result.at_bounds:
            z = result.beyond_bounds.get(name, math.nan)
            text += " at bound" + (f" (unconstrained optimum {z:+.2g} stderr beyond it)" if math.isfinite(z) else "")
        lines.append(text + _truth_text(name, value, err, truth))
    if result.correl is not None and result.nvarys > 1:
        pairs = []
        for i, a in enumerate(result.var_names):
            for b in result.var_names[i + 1:]:
                r = result.correl[a][b]
                if abs(r) >= min_correl:
                    pairs.append((abs(r), a, b, r))
        lines.append(f"[[Correlations]] (unreported correlations are < {min_correl:.3f})")
        for _, a, b, r in sorted(pairs, reverse=True):
            lines.append(f"    C({a}, {b}) = {r:+.4f}")
    ident = result.identifiability
    lines.append("[[Identifiability]]")
    lines.append(f"    scaled condition number = {ident.condition_number:.4g}, rank {ident.rank} of {result.nvarys}")
    if ident.explanation:
        lines.append(f"    {ident.explanation}")
    st = result.studentized
    if st.outliers:
        lines.append(f"[[Outliers]] (|externally studentised residual| > {st.threshold:.3g}, the Bonferroni "
                     f"{st.alpha:.0%} limit for {result.ndata} observations)")
        for i in st.outliers[:MAX_LISTED_OUTLIERS]:
            name = labels(i) if labels is not None else f"observation {i}"
            lines.append(f"    {name}: residual {result.residual[i]:.6g}, studentised "
                         f"{studentized_text(st.external[i])}, leverage {st.leverage[i]:.3g}")
        if len(st.outliers) > MAX_LISTED_OUTLIERS:
            lines.append(f"    ... and {len(st.outliers) - MAX_LISTED_OUTLIERS} more")
    return "\n".join(lines)


def _truth_text(name: str, value: float, err: float, truth: Mapping[str, float]) -> str:
    if name not in truth:
        return ""
    true = float(truth[name])
    text = f" truth = {true:.8g}"
    if math.isfinite(err) and err > 0.0:
        text += f" (z = {(value - true) / err:+.2f}"
        text += f", rel. error {(value - true) / true:+.2e})" if true != 0.0 else ")"
    elif true != 0.0:
        text += f" (rel. error {(value - true) / true:+.2e})"
    return text
