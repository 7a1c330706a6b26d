"""The text report of a fit (fcopt.fit.report), tested on its own with hand-made results."""

from __future__ import annotations

import types

import numpy as np

from fcopt.fit.report import MAX_LISTED_OUTLIERS, fit_report
from fcopt.fit.result import FitResult, Identifiability, ResidualStatistics, StudentizedResiduals


def _proxy(d):
    return types.MappingProxyType(dict(d))


def _result(*, values, stderr, fixed=(), at_bounds=(), beyond=None, outliers=(), ndata=20) -> FitResult:
    names = tuple(values)
    var_names = tuple(n for n in names if n not in fixed)
    q = 2.1
    residual = np.linspace(-1.0, 1.0, ndata)
    external = np.zeros(ndata)
    for i in outliers:
        external[i] = 9.0 + i
    return FitResult(
        names=names, var_names=var_names, fixed=tuple(fixed), init_values=_proxy({n: 1.0 for n in names}),
        values=_proxy(values), stderr=_proxy({n: stderr.get(n, np.nan) for n in names}),
        ci95=_proxy({n: (values[n] - q * stderr.get(n, np.nan), values[n] + q * stderr.get(n, np.nan))
                     for n in names}),
        covar=np.diag([stderr[n] ** 2 for n in var_names]),
        correl=_proxy({a: _proxy({b: 0.5 for b in var_names if b != a}) for a in var_names}),
        chisqr=1.0, redchi=1.0 / (ndata - len(var_names)), cost=0.5, ndata=ndata, nvarys=len(var_names),
        nfree=ndata - len(var_names), aic=-1.0, bic=-0.5, residual=residual, best_fit=None,
        residual_stats=ResidualStatistics(0.2, 0.0, 0.25, 1.0, 0, 2.0),
        studentized=StudentizedResiduals(np.full(ndata, 0.1), external, external, 3.5, tuple(outliers), 0.05),
        identifiability=Identifiability(np.array([1.0, 0.5]), 2.0, 2, (), (), ""),
        unidentifiable=None, at_bounds=tuple(at_bounds), beyond_bounds=_proxy(beyond or {}),
        bounds=_proxy({n: (-np.inf, np.inf) for n in names}), success=True, status="converged_gtol",
        message="converged: the scaled gradient fell below gtol", nfev=7, njev=5, nfev_nonfinite=0,
        polish_steps=1, relative_offset=1e-6, loss="linear", f_scale=1.0, absolute_sigma=False, method="test")


def test_true_values_are_printed_beside_the_fitted_ones():
    result = _result(values={"a": 2.0, "b": 0.5, "c": 3.0}, stderr={"a": 0.1, "b": 0.02}, fixed=("c",))
    text = fit_report(result, truth={"a": 1.9, "b": 0.5, "c": 3.0, "not_a_parameter": 7.0})
    line_a = next(line for line in text.splitlines() if line.strip().startswith("a:"))
    # z = (2.0 - 1.9) / 0.1 = +1.00, relative error (2.0 - 1.9) / 1.9 = +5.26e-02
    assert "truth = 1.9 (z = +1.00, rel. error +5.26e-02)" in line_a
    line_b = next(line for line in text.splitlines() if line.strip().startswith("b:"))
    assert "truth = 0.5 (z = +0.00" in line_b
    line_c = next(line for line in text.splitlines() if line.strip().startswith("c:"))
    assert "(fixed)" in line_c and "truth = 3" in line_c
    assert "not_a_parameter" not in text
    # without truth no truth column
    assert "truth" not in fit_report(result)
    # the method delegates to the same function
    assert result.fit_report(truth={"a": 1.9}) == fit_report(result, truth={"a": 1.9})


def test_layout_bounds_and_outliers():
    result = _result(values={"a": 2.0, "b": 0.0}, stderr={"a": 0.1, "b": 0.05}, at_bounds=("b",),
                     beyond={"b": 4.2}, outliers=tuple(range(MAX_LISTED_OUTLIERS + 2)))
    text = fit_report(result)
    for block in ("[[Fit Statistics]]", "[[Variables]]", "[[Correlations]]", "[[Identifiability]]", "[[Outliers]]"):
        assert block in text
    assert "at bound (unconstrained optimum +4.2 stderr beyond it)" in text
    assert "observation 0:" in text and f"observation {MAX_LISTED_OUTLIERS - 1}:" in text
    assert f"observation {MAX_LISTED_OUTLIERS}:" not in text and "... and 2 more" in text
    assert "C(a, b) = +0.5000" in text
    # observations named by the caller (a law names the file and row)
    assert "    m.csv: row 2: residual" in fit_report(result, labels=lambda i: f"m.csv: row {i + 2}")
    # min_correl hides weaker correlations
    assert "C(a, b)" not in fit_report(result, min_correl=0.6)
    # no outliers, no block
    assert "[[Outliers]]" not in fit_report(_result(values={"a": 1.0, "b": 1.0}, stderr={"a": 0.1, "b": 0.1}))
