"""Parametric sensitivity of NLP optima: the envelope theorem, the KKT system, the conditions.

Analytic answers where they exist (a discrete LQ problem is exactly quadratic in its initial
state; a projection onto a bound has a closed-form value function), central differences of
re-solves elsewhere.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from fcopt.errors import InputError
from fcopt.ocp import OCP, BoundaryConstraint, Parameter, Phase, RuntimeParameter, State
from fcopt.ocp.sensitivity import parametric_sensitivity
from test_ocp import lq, measuring_run


def test_lq_envelope_matches_the_quadratic_value_function() -> None:
    """J*(x0) = c x0^2 for the discrete problem (exactly quadratic), so dJ*/dx0 = 2 J*/x0; the
    continuous c = tanh(1)/2 holds to 1e-7 on 16 linear intervals (test_ocp)."""
    pb = lq(16, form="linear").build()
    x0 = 2.0
    sol = pb.solve(x0=[x0])
    ps = parametric_sensitivity(pb, sol)
    assert ps.names == ("lq.x0.x",)
    # IPOPT's default tol (1e-8) bounds the error of J* and of the multipliers
    assert ps.objective_gradient[0] == pytest.approx(2.0 * sol.objective / x0, rel=1e-7)
    assert ps.objective_gradient[0] == pytest.approx(math.tanh(1.0) * x0, rel=1e-6)
    # the primal route is independent (Hessian, Jacobians, a linear solve) and agrees
    assert ps.objective_gradient_kkt[0] == pytest.approx(ps.objective_gradient[0], rel=1e-8)
    c = ps.conditions
    assert c.converged and c.licq and c.strict_complementarity and c.ok
    assert c.n_inequality == 0 and c.rank_deficiency == 0 and c.kkt_residual < 1e-10


def _projection(duplicate: bool = False) -> OCP:
    """min (x - p)^2 over x >= 0 (a static parameter), J*(p) = min(p, 0)^2: dJ*/dp = 2 min(p, 0).

    At p = 0 the bound is weakly active (multiplier 0, slack 0); ``duplicate`` adds the same
    bound as a boundary row 2x >= 0, so at p < 0 two active rows have parallel gradients.
    """
    boundary = [BoundaryConstraint("twice the bound", lambda s: 2.0 * s.parameter("x"), lower=0.0,
                                   upper=math.inf)] if duplicate else []
    return OCP(states=[State("z")], controls=[], dynamics=lambda x, u, p: 0.0 * x,
               phases=[Phase("hold", 1.0, 1, initial={"z": 0.0})],
               parameters=[Parameter("x", lower=0.0, upper=10.0, guess=1.0), RuntimeParameter("p", value=1.0)],
               objective=lambda s: (s.parameter("x") - s.parameter("p")) ** 2, boundary=boundary)


@pytest.mark.parametrize("p", [1.0, -1.0, 0.5, -0.25])
def test_projection_value_function_derivative(p: float) -> None:
    pb = _projection().build()
    ps = parametric_sensitivity(pb, pb.solve(params={"p": p}), {"x": lambda s: s.parameter("x")})
    assert ps.objective_gradient[0] == pytest.approx(2.0 * min(p, 0.0), abs=1e-7)
    assert ps.objective_gradient_kkt[0] == pytest.approx(2.0 * min(p, 0.0), abs=1e-7)
    # x*(p) = max(p, 0): dx*/dp is 1 off the bound and 0 on it
    assert ps.gradients["x"][0] == pytest.approx(1.0 if p > 0 else 0.0, abs=1e-6)
    c = ps.conditions
    assert c.strict_complementarity and c.licq
    assert c.n_active == (1 if p < 0 else 0)


def test_weakly_active_bound_is_reported() -> None:
    """At p = 0 the bound has zero multiplier and zero slack: J* is differentiable but x* has a
    kink (left derivative 0, right 1), so strict complementarity must be reported failed."""
    pb = _projection().build()
    sol = pb.solve(params={"p": 0.0})
    ps = parametric_sensitivity(pb, sol)
    c = ps.conditions
    assert not c.strict_complementarity and not c.ok
    assert c.n_weakly_active == 1 and "parameter[x]" in c.weakly_active[0].label
    # the interior point stops at x* ~ sqrt(mu) off the bound; there dJ/dp = -2 (x* - p)
    x = sol.parameters["x"]
    assert 0.0 < x < 1e-3
    assert ps.objective_gradient[0] == pytest.approx(-2.0 * x, rel=1e-6)


def test_dependent_active_rows_fail_licq_but_keep_the_envelope() -> None:
    """The bound twice (x >= 0 and 2x >= 0), both active at p = -1: their gradients are
    parallel, so LICQ fails (rank deficiency 1); the multipliers are not unique, but neither row
    depends on p, so dJ*/dp = 2p = -2 still."""
    pb = _projection(duplicate=True).build()
    ps = parametric_sensitivity(pb, pb.solve(params={"p": -1.0}), {"x": lambda s: s.parameter("x")})
    c = ps.conditions
    assert not c.licq and c.rank_deficiency == 1 and c.n_active == 2
    assert ps.objective_gradient[0] == pytest.approx(-2.0, abs=1e-7)
    assert ps.gradients["x"][0] == pytest.approx(0.0, abs=1e-6)
    assert c.kkt_residual < 1e-8


@pytest.mark.parametrize("form", ["linear", "constant"])
def test_measuring_run_duration_sensitivity_against_resolves(form: str) -> None:
    """Two-phase maximum duration, T2 ~ L - 0.5 (test_ocp.measuring_run): dT2*/dL by the envelope
    theorem (J = -T2) and by the primal sensitivity against central differences of re-solves."""
    pb = measuring_run(form=form).build()
    sol = pb.solve(params={"L": 3.0})
    ps = parametric_sensitivity(pb, sol, {"T2": lambda s: s.duration("measure")})
    h = 1e-3
    t = [pb.solve(params={"L": 3.0 + s * h}, guess=sol).durations[1] for s in (-1, 1)]
    fd = (t[1] - t[0]) / (2 * h)
    # the discrete T2 lies below L - 0.5 by a gap that changes slowly with L (test_ocp): dT2/dL ~ 1
    assert 0.98 < fd < 1.0
    # IPOPT's tol 1e-8 over a step of 1e-3: the central difference is good to ~1e-5
    assert -ps.objective_gradient[0] == pytest.approx(fd, abs=1e-4)
    assert ps.gradients["T2"][0] == pytest.approx(fd, abs=1e-4)
    # the speed bound holds at every node of the coasting arc, more rows than the arc has
    # controls: LICQ fails, detected, and the regularised KKT system still gives dT2/dL
    assert not ps.conditions.licq and ps.conditions.rank_deficiency > 0


def test_bang_bang_kink_is_flagged_and_the_envelope_is_analytic() -> None:
    """Minimum-time double integrator from (x0, v0) = (-4, 0): t_f = -v0 + 2 sqrt(v0^2/2 - x0),
    so dt_f/dx0 = -0.5 and dt_f/dv0 = -1. The discrete switch sits on a mesh point and cannot
    move off it: one active row too many (LICQ fails), one-sided differences in v0 of -0.95 and
    -1.05. The envelope gives the analytic values; the primal sensitivity is off and the
    conditions say so (the linearised active rows cannot all hold)."""
    from test_ocp import double_integrator

    pb = double_integrator(20).build()
    sol = pb.solve(x0=[-4.0, 0.0])
    ps = parametric_sensitivity(pb, sol, {"t_f": lambda s: s.duration("move")})
    np.testing.assert_allclose(ps.objective_gradient, [-0.5, -1.0], atol=1e-5)
    c = ps.conditions
    assert not c.licq and c.n_active_rows > c.n_free_variables
    assert c.kkt_residual > 1e-3 and c.envelope_mismatch > 1e-2 and not c.ok
    h = 1e-4
    t = [pb.solve(x0=[-4.0, s * h], guess=sol).durations[0] for s in (-1, 1)]
    forward, backward = (t[1] - sol.durations[0]) / h, (sol.durations[0] - t[0]) / h
    assert forward - backward > 0.05          # a kink, not rounding (measured 0.0999)


def test_quantities_must_be_scalar_and_lam_p_present() -> None:
    pb = lq(4).build()
    sol = pb.solve(x0=[1.0])
    with pytest.raises(InputError, match="scalar"):
        parametric_sensitivity(pb, sol, {"x": lambda s: ca.vertcat(s.initial(0), s.final(0))})
    bare = type(sol)(**{**{f: getattr(sol, f) for f in sol.__dataclass_fields__}, "lam_p": None})
    with pytest.raises(InputError, match="lam_p"):
        parametric_sensitivity(pb, bare)
    assert np.asarray(sol.lam_p).shape == (1,)
