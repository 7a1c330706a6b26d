"""Tests of the generic least-squares core (fcopt.fit.core) and the NIST StRD validation."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.stats

from fcopt.errors import DataFileError, InputError, SolverError
from fcopt.fit import FitResult, curve_fit, least_squares
from fcopt.fit.nist import NIST_MODELS, fit_nist, matching_digits, read_strd

NIST_DIR = Path(__file__).parent / "data" / "nist-strd"


def _line(x, p):
    return p["a"] + p["b"] * x


# --------------------------------------------------------------------------------------
# NIST StRD: every dataset from both certified starts
# --------------------------------------------------------------------------------------


def test_nist_folder_holds_all_27_datasets():
    # The parametrised test below follows NIST_MODELS; a missing file must fail, not skip.
    assert len(NIST_MODELS) == 27
    assert sorted(p.stem for p in NIST_DIR.glob("*.dat")) == sorted(NIST_MODELS)


@pytest.mark.parametrize("start", [1, 2])
@pytest.mark.parametrize("name", sorted(NIST_MODELS))
def test_nist_strd_certified_values_and_stderr(name, start):
    data = read_strd(NIST_DIR / f"{name}.dat")
    result = fit_nist(data, start)
    assert result.success, result.message
    assert result.unidentifiable is None
    # Not data.dof: Rat43.dat states 9 degrees of freedom for 15 points and 4 parameters
    # (its residual SD, 28.26 = sqrt(RSS / 11), shows 11 is meant).
    assert result.nfree == data.y.size - len(data.certified_values)
    digits_values = min(matching_digits(result.values[k], v) for k, v in data.certified_values.items())
    digits_stderr = min(matching_digits(result.stderr[k], v) for k, v in data.certified_stderr.items())
    digits_rss = matching_digits(result.chisqr, data.residual_sum_of_squares)
    digits_sd = matching_digits(result.residual_stats.sd, data.residual_sd)
    # Required: 6 digits for values, 4 for standard errors. Lanczos1's
    # residuals (RSS 1.4e-25, |r| ~ 1e-13 against y ~ 1) sit at the rounding floor of
    # doubles, so its residual variance, and with it stderr and RSS, are known to ~3
    # digits only: 2 digits required there. Its values are well determined (certified
    # stderr/value ~ 5e-10), so they keep the 6-digit requirement.
    floor = 2.0 if name == "Lanczos1" else None
    assert digits_values >= 6.0, (name, start, digits_values)
    assert digits_stderr >= (floor or 4.0), (name, start, digits_stderr)
    assert digits_rss >= (floor or 6.0), (name, start, digits_rss)
    assert digits_sd >= (floor or 6.0), (name, start, digits_sd)


def test_read_strd_parses_header_and_data():
    data = read_strd(NIST_DIR / "Nelson.dat")
    assert data.x.shape == (data.y.size, 2)  # Nelson has two predictors
    assert data.y.size - len(data.certified_values) == data.dof == 125
    assert set(data.starts[0]) == set(data.starts[1]) == set(data.certified_values)
    assert "log[y]" in data.model
    # Certified RSS and residual SD are consistent: sd = sqrt(rss / dof), to the 11
    # digits NIST prints (relative 1e-9 leaves room for the last printed digit).
    assert math.isclose(data.residual_sd, math.sqrt(data.residual_sum_of_squares / data.dof), rel_tol=1e-9)


def test_read_strd_rejects_malformed_file(tmp_path):
    bad = tmp_path / "Broken.dat"
    bad.write_text("NIST/ITL StRD\nno header here\n")
    with pytest.raises(DataFileError, match="Broken.dat"):
        read_strd(bad)


def test_matching_digits():
    assert matching_digits(1.0, 1.0) == 15.0
    # 1.0001 vs 1: relative error 1e-4 -> 4 digits (up to rounding of log10).
    assert math.isclose(matching_digits(1.0001, 1.0), 4.0, rel_tol=1e-9)
    assert matching_digits(-1.0, 1.0) < 0.0  # a wrong sign matches no digit
    assert math.isnan(matching_digits(math.nan, 1.0))


# --------------------------------------------------------------------------------------
# Closed-form checks
# --------------------------------------------------------------------------------------


def _weighted_line_data():
    rng = np.random.default_rng(11)
    x = np.linspace(0.0, 10.0, 15)
    sigma = 0.1 + 0.05 * x
    y = 1.5 + 0.7 * x + sigma * rng.normal(size=x.size)
    return x, y, sigma


@pytest.mark.parametrize("absolute_sigma", [True, False])
def test_weighted_linear_fit_matches_closed_form(absolute_sigma):
    x, y, sigma = _weighted_line_data()
    result = curve_fit(_line, x, y, {"a": 0.0, "b": 0.0}, sigma=sigma, absolute_sigma=absolute_sigma)
    X = np.column_stack([np.ones_like(x), x])
    W = np.diag(1.0 / sigma**2)
    cov_abs = np.linalg.inv(X.T @ W @ X)
    beta = cov_abs @ X.T @ W @ y
    chisqr = float(np.sum(((X @ beta - y) / sigma) ** 2))
    cov = cov_abs if absolute_sigma else cov_abs * chisqr / (x.size - 2)
    # A linear problem: Gauss-Newton solves it in one step, so the fit equals the closed
    # form to rounding (cond(X) ~ 20); 1e-10 leaves room for trf's termination point.
    assert result.success
    np.testing.assert_allclose([result.values["a"], result.values["b"]], beta, rtol=1e-10)
    np.testing.assert_allclose(result.covar, cov, rtol=1e-10)
    np.testing.assert_allclose([result.stderr["a"], result.stderr["b"]], np.sqrt(np.diag(cov)), rtol=1e-10)
    assert math.isclose(result.chisqr, chisqr, rel_tol=1e-10)
    assert result.var_names == ("a", "b") and result.nfree == x.size - 2
    rho = cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
    assert math.isclose(result.correl["a"]["b"], rho, rel_tol=1e-10)
    q = scipy.stats.norm.ppf(0.975) if absolute_sigma else scipy.stats.t.ppf(0.975, x.size - 2)
    lo, hi = result.ci95["b"]
    assert math.isclose(hi - lo, 2.0 * q * result.stderr["b"], rel_tol=1e-12)
    np.testing.assert_allclose(result.best_fit, X @ beta, rtol=1e-10)
    np.testing.assert_allclose(result.residual, (X @ beta - y) / sigma, atol=1e-9)


def test_constant_law_is_the_mean_with_its_standard_error():
    rng = np.random.default_rng(3)
    y = 4.0 + rng.normal(size=12)
    result = curve_fit(lambda x, p: p["c"], np.arange(12.0), y, {"c": 0.0})
    # Mean and s/sqrt(n) are the closed form; linear problem, so rounding-level agreement.
    assert math.isclose(result.values["c"], float(np.mean(y)), rel_tol=1e-12)
    assert math.isclose(result.stderr["c"], float(np.std(y, ddof=1) / math.sqrt(y.size)), rel_tol=1e-10)


# --------------------------------------------------------------------------------------
# Fixed parameters, bounds, robust loss
# --------------------------------------------------------------------------------------


def _decay_data():
    rng = np.random.default_rng(5)
    x = np.linspace(0.0, 4.0, 40)
    y = 3.0 * np.exp(-1.2 * x) + 0.5 + rng.normal(0.0, 0.02, x.size)
    return x, y


def test_fixed_parameter_is_held_and_excluded_from_covariance():
    x, y = _decay_data()
    full = {"a": 1.0, "k": 0.5, "c": 0.5}
    result = curve_fit(lambda x, p: p["a"] * ca.exp(-p["k"] * x) + p["c"], x, y, full, fixed=["c"])
    reference = curve_fit(lambda x, p: p["a"] * ca.exp(-p["k"] * x) + 0.5, x, y, {"a": 1.0, "k": 0.5})
    assert result.success and result.fixed == ("c",) and result.var_names == ("a", "k")
    assert result.values["c"] == 0.5 and math.isnan(result.stderr["c"])
    assert result.covar.shape == (2, 2) and set(result.correl) == {"a", "k"}
    assert result.nvarys == 2 and result.nfree == x.size - 2
    # Same optimum of the same function: both are polished to ~1e-10, so 1e-8 is safe.
    for name in ("a", "k"):
        assert math.isclose(result.values[name], reference.values[name], rel_tol=1e-8)
        assert math.isclose(result.stderr[name], reference.stderr[name], rel_tol=1e-8)
    assert "(fixed)" in result.fit_report()


def test_active_bound_gives_the_constrained_optimum():
    rng = np.random.default_rng(2)
    x = np.linspace(0.1, 1.0, 20)
    y = 2.0 * x - 1.0 + rng.normal(0.0, 0.01, x.size)  # the unconstrained intercept is -1
    result = curve_fit(_line, x, y, {"a": 0.5, "b": 1.0}, bounds={"a": (0.0, np.inf)})
    assert result.success and result.at_bounds == ("a",)
    # trf keeps iterates strictly feasible and approaches an active bound geometrically;
    # 1e-10 is far below the intercept's stderr (~0.3).
    assert 0.0 <= result.values["a"] <= 1e-10
    # With a = 0 the slope is the least-squares slope through the origin; an intercept
    # error of 1e-10 moves it by < 1e-9 relative.
    assert math.isclose(result.values["b"], float(x @ y / (x @ x)), rel_tol=1e-8)
    assert "at bound" in result.fit_report()


def test_robust_loss_rejects_an_outlier():
    rng = np.random.default_rng(7)
    x = np.linspace(0.0, 10.0, 30)
    y = 1.0 + 2.0 * x + rng.normal(0.0, 0.1, x.size)
    y[7] += 5.0  # 50 standard deviations
    p0 = {"a": 0.0, "b": 1.0}
    plain = curve_fit(_line, x, y, p0)
    robust = curve_fit(_line, x, y, p0, loss="soft_l1", f_scale=0.1)
    assert robust.success and robust.loss == "soft_l1"
    for name, truth in (("a", 1.0), ("b", 2.0)):
        err_plain = abs(plain.values[name] - truth)
        err_robust = abs(robust.values[name] - truth)
        # The outlier biases ordinary least squares; the robust fit is within 3 of its
        # (IRLS) standard errors and at least 4x closer to the truth.
        assert err_robust < 3.0 * robust.stderr[name]
        assert err_robust < err_plain / 4.0
    assert robust.residual_stats.index_max_abs == 7


# --------------------------------------------------------------------------------------
# Identifiability and failure reporting
# --------------------------------------------------------------------------------------


def test_rank_deficient_model_is_reported_unidentifiable():
    rng = np.random.default_rng(1)
    x = np.linspace(0.0, 1.0, 20)
    y = 6.0 * x + rng.normal(0.0, 0.01, x.size)
    result = curve_fit(lambda x, p: p["a"] * p["b"] * x, x, y, {"a": 2.0, "b": 1.0})
    assert result.success  # the minimum is found; only its location is not unique
    assert result.covar is None and result.correl is None
    assert all(math.isnan(result.stderr[n]) for n in ("a", "b"))
    assert result.identifiability.rank == 1 and result.identifiability.rank_deficient
    assert "a" in result.unidentifiable and "b" in result.unidentifiable
    assert set(result.identifiability.null_directions[0]) == {"a", "b"}
    # The product is determined: it is the least-squares slope through the origin.
    assert math.isclose(result.values["a"] * result.values["b"], float(x @ y / (x @ x)), rel_tol=1e-8)
    with pytest.raises(SolverError, match="not identifiable"):
        result.raise_if_failed()
    assert result.raise_if_failed(allow_unidentifiable=True) is result
    json.dumps(result.summary(), allow_nan=False)


def test_parameter_without_influence_is_named():
    x = np.linspace(0.0, 1.0, 10)
    result = curve_fit(lambda x, p: p["a"] * x + 0.0 * p["c"], x, 3.0 * x + 0.1, {"a": 1.0, "c": 1.0})
    assert result.covar is None
    assert "do not depend on c" in result.unidentifiable
    assert dict(result.identifiability.null_directions[0]) == {"c": 1.0}


def test_strongly_correlated_pair_is_reported_but_identifiable():
    data = read_strd(NIST_DIR / "MGH10.dat")
    result = fit_nist(data, 2)
    pairs = {(a, b) for a, b, _ in result.identifiability.correlated_pairs}
    assert result.unidentifiable is None and result.covar is not None
    assert pairs and all(abs(result.correl[a][b]) > 0.99 for a, b in pairs)
    assert "strongly correlated" in result.identifiability.explanation


def test_failed_fit_says_so():
    data = read_strd(NIST_DIR / "MGH09.dat")
    result = fit_nist(data, 1, max_nfev=3)  # far too few evaluations for this start
    assert not result.success and result.status == "max_nfev"
    assert "maximum number" in result.message
    with pytest.raises(SolverError, match="failed"):
        result.raise_if_failed()


def test_summary_is_json_safe_and_result_is_frozen():
    x, y = _decay_data()
    law = lambda x, p: p["a"] * ca.exp(-p["k"] * x) + p["c"]  # noqa: E731
    result = curve_fit(law, x, y, {"a": 1, "k": 1, "c": 0}, fixed="c")
    summary = json.loads(json.dumps(result.summary(), allow_nan=False))
    assert summary["parameters"]["c"]["fixed"] is True and summary["parameters"]["c"]["stderr"] is None
    assert summary["success"] is True and summary["var_names"] == ["a", "k"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.chisqr = 0.0
    with pytest.raises(TypeError):
        result.values["a"] = 0.0
    with pytest.raises(ValueError):
        result.residual[0] = 0.0
    assert isinstance(result, FitResult)


# --------------------------------------------------------------------------------------
# Lower-level entry: residual vectors built by the caller
# --------------------------------------------------------------------------------------


def _decay_residual_function():
    x, y = _decay_data()
    p = ca.SX.sym("p", 3)
    r = p[0] * ca.exp(-p[1] * ca.DM(x)) + p[2] - ca.DM(y)
    return ca.Function("r", [p], [r]), x, y


def test_least_squares_forms_agree_with_curve_fit():
    f_vec, x, y = _decay_residual_function()
    p0 = {"a": 1.0, "k": 0.5, "c": 0.0}
    reference = curve_fit(lambda x, p: p["a"] * ca.exp(-p["k"] * x) + p["c"], x, y, p0)
    a, k, c = (ca.SX.sym(n) for n in "akc")
    f_named = ca.Function("r", [a, k, c], [a * ca.exp(-k * ca.DM(x)) + c - ca.DM(y)], ["a", "k", "c"], ["r"])
    p_sym = ca.SX.sym("p", 3)
    jac = ca.Function("J", [p_sym], [ca.jacobian(f_vec(p_sym), p_sym)])
    fits = [
        least_squares(f_vec, p0),
        least_squares(f_named, p0),
        least_squares(f_vec, p0, jac=jac),
        least_squares(lambda p: p["a"] * ca.exp(-p["k"] * ca.DM(x)) + p["c"] - ca.DM(y), p0),
    ]
    for fit in fits:
        assert fit.success and fit.best_fit is None
        # Same optimum, each polished to ~1e-10 relative.
        for name in p0:
            assert math.isclose(fit.values[name], reference.values[name], rel_tol=1e-8)
            assert math.isclose(fit.stderr[name], reference.stderr[name], rel_tol=1e-8)


def test_mx_tracing_gives_the_sx_result():
    x, y = _decay_data()
    law = lambda x, p: p["a"] * ca.exp(-p["k"] * x) + p["c"]  # noqa: E731
    p0 = {"a": 1.0, "k": 0.5, "c": 0.0}
    sx, mx = curve_fit(law, x, y, p0), curve_fit(law, x, y, p0, symbolic="MX")
    # Same arithmetic in another graph type; both polished to ~1e-10 relative.
    for name in p0:
        assert math.isclose(sx.values[name], mx.values[name], rel_tol=1e-8)
        assert math.isclose(sx.stderr[name], mx.stderr[name], rel_tol=1e-8)


def test_least_squares_through_an_integrator_recovers_twin_parameters():
    # Twin experiment: data from the exact solution of dx/dt = -k x, x(0) = x0; the
    # residual goes through CVODES (an MX Function) and its sensitivities.
    t = np.linspace(0.2, 2.0, 10)
    k_true, x0_true = 1.3, 2.0
    state, rate = ca.MX.sym("x"), ca.MX.sym("k")
    integ = ca.integrator(
        "decay", "cvodes", {"x": state, "p": rate, "ode": -rate * state}, 0.0, t,
        {"abstol": 1e-12, "reltol": 1e-12},
    )
    p = ca.MX.sym("p", 2)
    xs = integ(x0=p[1], p=p[0])["xf"]
    residual = ca.Function("r", [p], [xs - ca.DM(x0_true * np.exp(-k_true * t)).T])
    result = least_squares(residual, {"k": 1.0, "x0": 1.0})
    assert result.success
    # Integrator tolerance 1e-12 gives trajectory errors ~1e-10 (measured 5e-11), which
    # bias the noise-free optimum by about as much; 1e-7 is a safe margin.
    assert math.isclose(result.values["k"], k_true, rel_tol=1e-7)
    assert math.isclose(result.values["x0"], x0_true, rel_tol=1e-7)


def test_failed_evaluations_at_trial_points_shrink_the_trust_region():
    # dx/dt = k x², x(0) = 1 blows up at t = 1/k: CVODES fails for k > 1/1.5. From k = 0.5
    # towards the truth 0.6 the first trial step overshoots into that region (k ~ 0.73).
    t = np.linspace(0.1, 1.5, 8)
    state, rate = ca.MX.sym("x"), ca.MX.sym("k")
    integ = ca.integrator(
        "blowup", "cvodes", {"x": state, "p": rate, "ode": rate * state**2}, 0.0, t,
        {"abstol": 1e-10, "reltol": 1e-10},
    )
    p = ca.MX.sym("p", 1)
    residual = ca.Function("r", [p], [integ(x0=1.0, p=p)["xf"] - ca.DM(1.0 / (1.0 - 0.6 * t)).T])
    result = least_squares(residual, {"k": 0.5})
    assert result.success and result.nfev_nonfinite >= 1
    # Integrator tolerance 1e-10 limits the noise-free optimum to ~1e-8 (measured 1.4e-8).
    assert math.isclose(result.values["k"], 0.6, rel_tol=1e-7)


# --------------------------------------------------------------------------------------
# Input validation: one-line InputError naming the argument
# --------------------------------------------------------------------------------------

_X = np.linspace(0.0, 1.0, 8)
_Y = 1.0 + 2.0 * _X
_P0 = {"a": 0.0, "b": 1.0}


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"p0": {}}, "p0"),
        ({"p0": {"a": math.nan, "b": 1.0}}, "p0"),
        ({"x": _X[:-1]}, "x"),
        ({"x": np.column_stack([_X, _X]).T}, "x"),
        ({"x": np.where(_X > 0.5, np.inf, _X)}, "x"),
        ({"y": np.where(_X > 0.5, np.nan, _Y)}, "y"),
        ({"sigma": 0.0}, "sigma"),
        ({"sigma": -np.ones(_X.size)}, "sigma"),
        ({"sigma": np.ones(3)}, "sigma"),
        ({"bounds": {"a": (1.0, 2.0)}}, "p0"),
        ({"bounds": {"q": (0.0, 1.0)}}, "bounds"),
        ({"bounds": {"a": (1.0, -1.0)}}, "bounds"),
        ({"fixed": ["q"]}, "fixed"),
        ({"fixed": ["a", "b"]}, "fixed"),
        ({"x": _X[:1], "y": _Y[:1]}, "y"),
        ({"loss": "l1"}, "loss"),
        ({"f_scale": 0.0}, "f_scale"),
        ({"max_nfev": 0}, "max_nfev"),
        ({"ftol": 1e-20}, "ftol"),
        ({"law": lambda x, p: ca.vertcat(x, x)}, "law"),
        ({"law": lambda x, p: p["a"] / (x - _X[2]) + p["b"]}, "p0"),
    ],
)
def test_curve_fit_rejects_bad_input(kwargs, argument):
    call = {"law": _line, "x": _X, "y": _Y, "p0": _P0} | kwargs
    law, x, y, p0 = (call.pop(k) for k in ("law", "x", "y", "p0"))
    with pytest.raises(InputError, match=rf"^{argument}: ") as info:
        curve_fit(law, x, y, p0, **call)
    assert "\n" not in str(info.value)


def test_least_squares_rejects_bad_input():
    f_vec, _, _ = _decay_residual_function()
    p0 = {"a": 1.0, "k": 0.5, "c": 0.0}
    with pytest.raises(InputError, match=r"^residual: "):
        least_squares(f_vec, {"a": 1.0, "k": 0.5})  # 2 names for a 3-vector
    with pytest.raises(InputError, match=r"^residual: "):
        least_squares(f_vec, {"a": 1.0, "k": 0.5, "c": 0.0, "d": 0.0, "e": 0.0})
    with pytest.raises(InputError, match=r"^residual: "):
        least_squares(lambda p: ca.vertcat(p["a"] - 1.0), {"a": 0.0, "b": 0.0})  # 1 residual, 2 parameters
    with pytest.raises(InputError, match=r"^residual: "):
        least_squares("not a function", p0)
    bad_jac = ca.Function("J", [ca.SX.sym("p", 3)], [ca.SX.zeros(2, 3)])
    with pytest.raises(InputError, match=r"^jac: "):
        least_squares(f_vec, p0, jac=bad_jac)


def test_unknown_options_are_rejected():
    with pytest.raises(TypeError):
        curve_fit(_line, _X, _Y, _P0, sigmas=1.0)
    with pytest.raises(TypeError):
        least_squares(lambda p: p["a"] - _Y, {"a": 0.0}, methd="lm")


# --------------------------------------------------------------------------------------
# One row traced, mapped over the data
# --------------------------------------------------------------------------------------


def test_the_law_is_traced_once_on_a_single_row():
    shapes = []

    def law(x, p):
        shapes.append(x.shape)
        return p["a"] * x[:, 0] + p["b"] * ca.sin(x[:, 1])

    rng = np.random.default_rng(4)
    x = rng.uniform(0.0, 2.0, (5000, 2))
    y = 1.5 * x[:, 0] + 0.3 * np.sin(x[:, 1]) + rng.normal(0.0, 0.01, 5000)
    result = curve_fit(law, x, y, {"a": 1.0, "b": 1.0})
    assert shapes == [(1, 2)]                   # one trace, on one observation
    assert result.success
    # the mapped model is the law row by row: the same numbers as numpy's
    np.testing.assert_allclose(result.best_fit, result.values["a"] * x[:, 0] + result.values["b"] * np.sin(x[:, 1]),
                               rtol=1e-14, atol=1e-14)


# --------------------------------------------------------------------------------------
# Studentised residuals, leverages and the outlier test
# --------------------------------------------------------------------------------------


def test_studentised_residuals_match_leave_one_out_refits():
    # For a model linear in its parameters the externally studentised residual is exactly
    # the leave-one-out prediction error over its standard deviation; refit without each
    # point and compare (tolerance: rounding of two least-squares solutions, 1e-9).
    rng = np.random.default_rng(11)
    x = np.linspace(0.0, 4.0, 15)
    y = 0.5 + 1.2 * x - 0.1 * x**2 + rng.normal(0.0, 0.05, x.size)

    def law(x, p):
        return p["a"] + p["b"] * x + p["c"] * x**2

    p0 = {"a": 0.0, "b": 1.0, "c": 0.0}
    result = curve_fit(law, x, y, p0)
    st = result.studentized
    X = np.column_stack([np.ones_like(x), x, x**2])
    np.testing.assert_allclose(st.leverage, np.diag(X @ np.linalg.solve(X.T @ X, X.T)), rtol=1e-10, atol=1e-12)
    s = result.residual_stats.sd
    np.testing.assert_allclose(st.internal, result.residual / (s * np.sqrt(1.0 - st.leverage)), rtol=1e-12)
    for i in range(x.size):
        keep = np.arange(x.size) != i
        loo = curve_fit(law, x[keep], y[keep], p0)
        prediction = law(x[i], loo.values)
        e_i = y[i] - prediction
        # Var(prediction error) = s_(i)² (1 + x_iᵀ (X_(i)ᵀX_(i))⁻¹ x_i) = s_(i)² / (1 - h_i)
        t_ref = -e_i / (loo.residual_stats.sd * np.sqrt(1.0 / (1.0 - st.leverage[i])))
        assert st.external[i] == pytest.approx(t_ref, rel=1e-9)
    # the Bonferroni limit of the outlier test
    assert st.threshold == pytest.approx(scipy.stats.t.ppf(1.0 - 0.05 / (2 * x.size), x.size - 3 - 1), rel=1e-12)


def test_an_outlier_is_flagged_and_clean_data_are_not():
    rng = np.random.default_rng(5)
    x = np.linspace(0.0, 10.0, 40)
    y = 1.0 + 2.0 * x + rng.normal(0.0, 0.1, x.size)
    clean = curve_fit(_line, x, y, {"a": 0.0, "b": 1.0})
    assert clean.studentized.outliers == ()
    y[13] += 1.0                                  # 10 standard deviations
    dirty = curve_fit(_line, x, y, {"a": 0.0, "b": 1.0})
    assert dirty.studentized.outliers == (13,)
    assert dirty.summary()["outliers"]["indices"] == [13]
    assert "[[Outliers]]" in dirty.fit_report() and "observation 13" in dirty.fit_report()


def test_robust_standard_errors_match_the_scatter_of_the_estimates():
    # Huber's covariance of an M-estimator against 300 noise draws, each with one outlier
    # of 100 standard deviations: the mean standard error must match the standard
    # deviation of the estimates within the sampling error of 300 draws (SD of an SD
    # ~ 4 %, so [0.8, 1.25]). The IRLS form s²(JᵀWJ)⁻¹ lets the outlier add f_scale·|r| to
    # s² and overstated the errors 2.2-2.4x here (soft_l1, huber; cauchy bounds it).
    rng = np.random.default_rng(2024)
    x = np.linspace(0.0, 10.0, 30)
    for loss, f_scale in (("soft_l1", 0.13), ("huber", 0.13), ("cauchy", 0.24)):
        est, err = [], []
        for _ in range(300):
            y = 1.0 + 2.0 * x + rng.normal(0.0, 0.1, x.size)
            y[rng.integers(x.size)] += 10.0
            fit = curve_fit(_line, x, y, {"a": 1.0, "b": 2.0}, loss=loss, f_scale=f_scale)
            est.append(fit.values["b"])
            err.append(fit.stderr["b"])
        ratio = float(np.mean(err) / np.std(est, ddof=1))
        assert 0.8 <= ratio <= 1.25, (loss, ratio)


def test_how_far_beyond_a_bound_the_data_push():
    rng = np.random.default_rng(8)
    x = np.linspace(0.0, 1.0, 30)
    noise = rng.normal(0.0, 0.05, x.size)
    bounds = {"b": (0.0, np.inf)}
    # the truth on the bound, and noise that tilts the line to a slope of -0.03 (about one
    # standard error): the bound clips noise only
    tilt = curve_fit(_line, x, 1.0 + noise, {"a": 1.0, "b": 0.5}).values["b"] + 0.03
    at_limit = curve_fit(_line, x, 1.0 + noise - tilt * x, {"a": 1.0, "b": 0.5}, bounds=bounds)
    # the data want b = -1, far below the bound
    pushed = curve_fit(_line, x, 1.0 - 1.0 * x + noise, {"a": 1.0, "b": 0.5}, bounds=bounds)
    assert pushed.at_bounds == ("b",)
    z = pushed.beyond_bounds["b"]
    # the unconstrained line's slope over its standard error (a linear model: exact)
    free = curve_fit(_line, x, 1.0 - 1.0 * x + noise, {"a": 1.0, "b": 0.5})
    assert z == pytest.approx(-free.values["b"] / pushed.stderr["b"], rel=1e-6)
    assert z > 3.0      # (the residual SD at the clipped fit inflates the stderr: ~5 here)
    assert at_limit.at_bounds == ("b",)
    assert at_limit.beyond_bounds["b"] == pytest.approx(0.03 / at_limit.stderr["b"], rel=1e-6)
    assert at_limit.beyond_bounds["b"] < 3.0
