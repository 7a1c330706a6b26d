"""Structured derivatives of fcopt.ocp (``Transcription(derivatives="structured")``).

The gradient, constraint Jacobian and upper-triangular Hessian of the Lagrangian that the
structured mode hands to IPOPT are compared with the ones CasADi builds itself from the
expanded (SX) NLP, at random points (variables, runtime parameters, multipliers). Both
are exact derivatives of the same expressions, summed in another order, so they agree to
rounding: the tests assert ``max |a - b| <= 1e-11 * max(1, max |b|)`` (measured at most
2e-15 relative on these problems). Solves from the same start must reach the same optimum
(IPOPT tol 1e-8, so 1e-6 on variables and objective) with iteration counts within 2.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fcopt.errors import OptionError
from fcopt.ocp import (
    OCP,
    BoundaryConstraint,
    Control,
    Duration,
    Parameter,
    PathConstraint,
    Phase,
    RuntimeParameter,
    State,
)
from fcopt.ocp.transcription import DEFAULT_DERIVATIVES, DERIVATIVES
from test_ocp import bryson_denham, double_integrator, measuring_run

RTOL = 1e-11  # relative to the largest reference entry (or 1)
X_ATOL = 1e-6  # optima agree to IPOPT's tolerance (tol 1e-8 on the scaled NLP)
ITER_SLACK = 2


def rich(mesh=(4, 5), *, scheme="radau", form="linear", mode="per_interval", fixed=False) -> OCP:
    """Two phases with everything the transcription couples: nonlinear and time-dependent
    dynamics (own dynamics in phase b), a static and a runtime parameter, runtime initial
    state, path constraints depending on t, Lagrange terms in both phases, a slew limit,
    a nonlinear boundary constraint and a nonlinear Mayer term mixing both durations and
    the static parameter."""
    k_ref = dict(ref=2.0, ref0=0.1)

    def dyn_a(x, u, p, t):
        return ca.vertcat(x[1], p[0] * u - p[1] * x[1] ** 2 + 0.1 * ca.sin(t))

    def dyn_b(x, u, p, t):
        return ca.vertcat(x[1] * ca.cos(0.1 * x[0]), p[0] * u - p[1] * x[1] + 0.2 * t * x[0])

    da = Duration.fixed(1.0) if fixed else Duration(lower=0.2, upper=5.0, guess=1.0, ref=2.0)
    db = Duration(lower=0.2, upper=5.0, guess=1.5)
    return OCP(
        states=[State("x", ref=2.0), State("v", ref0=0.5, defect_ref=3.0)],
        controls=[Control("u", lower=-2.0, upper=2.0, ref=2.0, rate=8.0)],
        dynamics=dyn_a,
        phases=[
            Phase("a", da, mesh[0], runtime_initial=True,
                  path=[PathConstraint("xv", lambda x, u, p, t: x[0] * x[1] + u**2 * t, upper=10.0, ref=5.0)],
                  lagrange=lambda x, u, p: 0.5 * u**2 + 0.1 * x[0] ** 2 * x[1]),
            Phase("b", db, mesh[1], dynamics=dyn_b, path_at_ends=True,
                  path=[PathConstraint("pair", lambda x, u, p, t: ca.vertcat(x[1] * t, x[0] ** 2 - p[1] * u),
                                       lower=[-20.0, -20.0], upper=[20.0, 20.0])],
                  lagrange=lambda x, u, p, t: u**2 * (1 + 0.1 * t)),
        ],
        parameters=[Parameter("k", lower=0.5, upper=2.0, guess=1.0, **k_ref), RuntimeParameter("c", value=0.3)],
        boundary=[BoundaryConstraint("end", lambda s: s.final("b", "x") ** 2 + s.final("b", "v"),
                                     lower=0.5, upper=2.0)],
        objective=lambda s: s.duration("a") * s.duration("b") + 0.1 * s.parameter("k") ** 2,
        scheme=scheme, control_form=form, duration_mode=mode,
    )


CASES = {
    "bryson_denham": lambda: bryson_denham(6),
    "bryson_denham_linear_gauss": lambda: bryson_denham(5, form="linear", scheme="legendre"),
    "double_integrator": lambda: double_integrator(7),
    "double_integrator_scalar_gauss": lambda: double_integrator(6, scheme="legendre", mode="scalar"),
    "measuring_run": lambda: measuring_run(4, 6),
    "measuring_run_gauss_constant": lambda: measuring_run(3, 5, form="constant", scheme="legendre"),
    "rich": lambda: rich(),
    "rich_gauss_constant_scalar": lambda: rich(scheme="legendre", form="constant", mode="scalar"),
    "rich_fixed_first_phase": lambda: rich((3, 4), fixed=True),
}


def derivative_functions(problem) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The gradient, Jacobian and Hessian Functions IPOPT calls for ``problem``."""
    s = problem.solver
    return s.get_function("nlp_grad_f"), s.get_function("nlp_jac_g"), s.get_function("nlp_hess_l")


def assert_rounding_equal(actual, expected, what: str) -> None:
    a = np.asarray(ca.DM(actual).full(), dtype=float)
    e = np.asarray(ca.DM(expected).full(), dtype=float)
    assert a.shape == e.shape, what
    err = np.max(np.abs(a - e)) if a.size else 0.0
    scale = max(1.0, float(np.max(np.abs(e))) if e.size else 0.0)
    assert err <= RTOL * scale, f"{what}: max difference {err:.3g} at scale {scale:.3g}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_structured_derivatives_equal_casadi_expanded(case: str) -> None:
    ocp = CASES[case]()
    mine = ocp.build(derivatives="structured")
    ref = ocp.build(derivatives="expand")
    assert mine.derivatives == "structured" and ref.derivatives == "expand"
    assert (mine.n_variables, mine.n_constraints) == (ref.n_variables, ref.n_constraints)
    gf, jg, hl = derivative_functions(mine)
    gf0, jg0, hl0 = derivative_functions(ref)
    # The structured Hessian is an upper triangle, as IPOPT's interface requires.
    assert hl.sparsity_out(0).is_triu()
    rng = np.random.default_rng(7)
    for _ in range(3):
        p = rng.uniform(0.5, 1.5, mine.n_runtime)
        w0 = mine.initial_guess(None, p)
        w = w0 + 0.3 * rng.standard_normal(w0.size)
        lam_f = rng.uniform(0.5, 2.0)
        lam_g = rng.standard_normal(mine.n_constraints)
        for a, e, name in zip(gf(w, p), gf0(w, p), ("f", "grad_f"), strict=True):
            assert_rounding_equal(a, e, f"{case}: {name}")
        for a, e, name in zip(jg(w, p), jg0(w, p), ("g", "jac_g"), strict=True):
            assert_rounding_equal(a, e, f"{case}: {name}")
        assert_rounding_equal(hl(w, p, lam_f, lam_g), hl0(w, p, lam_f, lam_g), f"{case}: hess_lag")


def _solve(problem, case: str):
    if case.startswith("double_integrator"):
        return problem.solve(x0=[-1.0, 0.0])
    if case.startswith("rich"):
        return problem.solve(x0={"x": 0.0, "v": 0.5})
    return problem.solve()


@pytest.mark.parametrize("case", ["bryson_denham", "bryson_denham_linear_gauss", "double_integrator",
                                  "double_integrator_scalar_gauss", "measuring_run", "rich"])
def test_structured_solves_reach_the_expanded_optimum(case: str) -> None:
    ocp = CASES[case]()
    ref = _solve(ocp.build(derivatives="expand"), case)
    for mode in ("structured", "mx"):
        sol = _solve(ocp.build(derivatives=mode), case)
        assert sol.success and ref.success, (mode, sol.stats.status, ref.stats.status)
        assert sol.objective == pytest.approx(ref.objective, rel=X_ATOL, abs=X_ATOL)
        np.testing.assert_allclose(sol.x, ref.x, rtol=0, atol=X_ATOL)
        assert abs(sol.stats.iterations - ref.stats.iterations) <= ITER_SLACK, (mode, sol.stats.iterations,
                                                                               ref.stats.iterations)


def test_runtime_parameters_resolve_without_rebuild() -> None:
    # The structured functions take the runtime parameters as inputs, like CasADi's own.
    pb = measuring_run(4, 6).build(derivatives="structured")
    ref = measuring_run(4, 6).build(derivatives="expand")
    for L in (3.0, 5.0):
        a, b = pb.solve(params={"L": L}), ref.solve(params={"L": L})
        assert a.success and b.success
        assert a.durations == pytest.approx(b.durations, abs=X_ATOL)


def test_derivative_option() -> None:
    ocp = double_integrator(4)
    assert ocp.build().derivatives == DEFAULT_DERIVATIVES == "structured"
    for mode in DERIVATIVES:
        assert ocp.build(derivatives=mode).derivatives == mode


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"derivatives": "sx"}, "derivatives must be one of"),
        ({"derivatives": "structured", "jit": True}, "must be 'mx'"),
        ({"derivatives": "structured", "nlpsol_options": {"hess_lag": None}}, "Transcription arguments"),
    ],
)
def test_bad_derivative_options_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(OptionError, match=match):
        double_integrator(4).build(**kwargs)
