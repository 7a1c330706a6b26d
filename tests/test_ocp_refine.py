"""Mesh refinement of fcopt.ocp: errors must fall under refinement to a stated accuracy.

Every test asserts a monotone decrease of the true error (known optimum) along the
refinement history and a final accuracy; the final accuracies sit a factor 2-10 above the
measured values so that a change in IPOPT's path does not flip them, yet well below the
first iterate's error, so a refinement that does nothing fails.
"""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_bvp

from fcopt.errors import InputError
from fcopt.ocp import OCP, Control, Parameter, Phase, State, mesh_errors, refine
from fcopt.ocp.refine import REFINEMENT_STATUSES, MeshError, split_intervals, split_mesh
from test_ocp import ELL, bryson_denham, double_integrator


def logistic(mesh=1, degree=2) -> OCP:
    """x' = r x (1 - x), x(0) = 0.1, x(1) = 0.5: r = ln 9 (no control, a static parameter)."""
    return OCP(
        states=[State("x")], controls=[],
        dynamics=lambda x, u, p: p[0] * x * (1 - x),
        phases=[Phase("grow", 1.0, mesh, initial={"x": 0.1}, final={"x": 0.5})],
        parameters=[Parameter("rate", lower=0.0, upper=10.0, guess=1.0)],
        objective=lambda s: s.parameter("rate"),
        degree=degree,
    )


def test_residual_driven_refinement_on_nonlinear_dynamics() -> None:
    steps = []
    res = refine(logistic(), tol=1e-7, max_iter=8, on_step=steps.append)
    assert res.converged and len(steps) == len(res.history) >= 3
    errs = [abs(h.objective - math.log(9.0)) for h in res.history]
    defects = [h.max_defect for h in res.history]
    assert all(a > b for a, b in itertools.pairwise(defects)), defects
    assert errs[-1] < 1e-6 < errs[0]  # measured 2e-7 final, 9e-3 first
    assert defects[-1] <= 1e-7
    assert res.history[0].intervals == (1,) and res.history[1].intervals == (4,)  # max_split


def test_bang_bang_switch_is_localised() -> None:
    # Fractions chosen so that halving never lands on the switch at T/2 exactly.
    res = refine(double_integrator([1.0, 1.0, 1.3, 1.0]), tol=1e-8, control_tol=1e-3,
                 max_iter=14, x0=[-1.0, 0.0])
    assert res.converged
    errs = [h.objective - 2.0 for h in res.history]
    assert all(e > -1e-7 for e in errs)  # no discrete solution beats the true minimum time
    assert all(a > b for a, b in itertools.pairwise(errs)), errs
    assert errs[-1] < 1e-6 and errs[0] > 1e-2  # measured 1.2e-7 and 3.8e-2
    # Refinement went to the switch: the first interval (u = 1 on both sides) stays whole
    # and the shortest interval touches T/2.
    frac = res.ocp.phases[0].mesh
    assert frac[0] == pytest.approx(1.0 / 4.3, rel=1e-12)
    edges = np.concatenate([[0.0], np.cumsum(frac)])
    k = int(np.argmin(frac))
    assert abs(0.5 * (edges[k] + edges[k + 1]) - 0.5) < 0.01  # start mesh: intervals 23 % wide


@pytest.mark.parametrize("form", ["constant", "linear"])
def test_state_constrained_arc_converges(form: str) -> None:
    # J converges as h^2 with constant controls: a relative objective check of 1e-6 would
    # take ~3000 intervals, so that form is checked to 1e-4.
    res = refine(bryson_denham(8, form=form), tol=1e-6, path_tol=1e-6, control_tol=1e-3, max_iter=8,
                 objective_tol=1e-4 if form == "constant" else 1e-6)
    assert res.converged
    errs = [abs(h.objective - 4.0 / (9.0 * ELL)) for h in res.history]
    paths = [h.max_path for h in res.history]
    assert all(a > b for a, b in itertools.pairwise(errs)), errs
    assert paths[-1] <= 1e-6 < paths[0]
    # Measured final errors: 1.4e-4 (constant, O(h^2)) and 1.4e-7 (linear).
    assert errs[-1] < (5e-3 if form == "constant" else 1e-5)
    assert errs[-1] < errs[0] / 30


def test_mesh_errors_vanish_for_an_exact_discretisation() -> None:
    pb = double_integrator(20).build()
    sol = pb.solve(x0=[-1.0, 0.0])
    (err,) = mesh_errors(pb, sol)
    assert isinstance(err, MeshError) and err.defect.shape == (20,)
    # The cubic polynomial reproduces x'' = +-1 exactly: only rounding and IPOPT's 1e-8 remain.
    assert err.max_defect < 1e-8
    assert err.max_path == 0.0
    # The switch shows up in the control measure of exactly the two intervals around it.
    assert np.count_nonzero(err.control > 1e-6) == 2


def test_split_mesh_rule() -> None:
    frac = np.array([0.25, 0.25, 0.5])
    err = MeshError("p", defect=np.array([0.0, 1e-3, 1e-12]), path=np.array([1.0, 0.0, 0.0]),
                    control=np.zeros(3))
    new = split_mesh(frac, err, tol=1e-6, path_tol=1e-3, control_tol=None, degree=3, max_split=4)
    # (1e-3 / 1e-6) ** (1/4) = 5.6 -> capped at 4; the path violation halves the first.
    np.testing.assert_allclose(new, [0.125, 0.125] + [0.0625] * 4 + [0.5])
    assert new.sum() == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"tol": 0.0}, "tol"), ({"path_tol": -1.0}, "path_tol"), ({"max_iter": 0}, "max_iter"),
     ({"max_split": 1}, "max_split")],
)
def test_refine_argument_errors(kwargs: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        refine(logistic(), **kwargs)


def test_refine_stops_at_max_intervals() -> None:
    res = refine(logistic(), tol=1e-12, max_iter=8, max_intervals=10)
    assert not res.converged
    assert max(res.history[-1].intervals) <= 10


def test_split_intervals() -> None:
    np.testing.assert_allclose(split_intervals([0.5, 0.25, 0.25], [1, 2, 1]), [0.5, 0.125, 0.125, 0.25])
    with pytest.raises(InputError, match="parts"):
        split_intervals([0.5, 0.5], [1, 0])


# --------------------------------------------------------------------------- long horizon
HORIZON_S = 1e4


def long_horizon(form: str = "constant", mesh: int = 50) -> OCP:
    """x' = -x^3 + u, x(0) = 1, x(T) = 1.5, 0 <= x <= 2, -1 <= u <= 8, min 1/2 int (x^2 + u^2)
    over T = 1e4 s: fast transients at both ends of a long idle arc."""
    return OCP(
        states=[State("x", lower=0, upper=2)], controls=[Control("u", lower=-1, upper=8)],
        dynamics=lambda x, u, p: -x**3 + u,
        phases=[Phase("run", HORIZON_S, mesh, initial={"x": 1.0}, final={"x": 1.5},
                      lagrange=lambda x, u, p: 0.5 * (x**2 + u**2))],
        control_form=form,
    )


def long_horizon_optimum() -> float:
    """J* of :func:`long_horizon` as T -> inf (the difference at T = 1e4 s is ~exp(-2e4)).

    Pontryagin: u = -lam, and H = 1/2 (x^2 + u^2) + lam (-x^3 + u) = 0 on the optimal path
    of an autonomous problem with free time between the arcs, so lam = -x^3 + sqrt(x^6 + x^2)
    on the arc from x = 1 into the saddle at x = 0, and lam = -x^3 - sqrt(x^6 + x^2) on the
    arc out of it to x = 1.5. With L dt = -lam dx, J = int_0^1 (sqrt(s^6 + s^2) - s^3) ds +
    int_0^1.5 (sqrt(s^6 + s^2) + s^3) ds, where int_0^a s sqrt(s^4 + 1) ds = w(a^2) and
    w(z) = (z sqrt(z^2 + 1) + asinh z) / 4.
    """

    def w(z: float) -> float:
        return (z * math.sqrt(z * z + 1.0) + math.asinh(z)) / 4.0

    return (w(1.0) - 1.0 / 4.0) + (w(1.5**2) + 1.5**4 / 4.0)


def test_long_horizon_optimum_matches_the_pontryagin_bvp() -> None:
    # The closed form, checked against an independent solution of the two-point boundary
    # value problem of the Pontryagin system (J as a third state) on T = 30 s, where the
    # horizon truncation is ~exp(-30) = 1e-13.
    T = 30.0
    t = np.linspace(0.0, T, 301)

    def rhs(t, y):
        x, lam, _ = y
        return np.vstack([-x**3 - lam, -x + 3 * x**2 * lam, 0.5 * (x**2 + lam**2)])

    def bc(a, b):
        return np.array([a[0] - 1.0, b[0] - 1.5, a[2]])

    guess = np.vstack([np.exp(-t) + 1.5 * np.exp(t - T), np.zeros_like(t), np.zeros_like(t)])
    bvp = solve_bvp(rhs, bc, t, guess, tol=1e-10, max_nodes=100000)
    assert bvp.status == 0
    x, u = bvp.y[0], -bvp.y[1]
    # The bounds of long_horizon are inactive, so its optimum is the unbounded one.
    assert 0.0 < x.min() and x.max() <= 1.5 + 1e-12 and -1.0 < u.min() and u.max() < 8.0
    # solve_bvp's tol 1e-10 bounds the collocation residual; measured agreement 5e-14.
    assert bvp.y[2, -1] == pytest.approx(long_horizon_optimum(), rel=1e-9)


def test_long_horizon_refinement_does_not_claim_convergence_it_has_not_reached() -> None:
    # The call that once reported converged=True at J = 3.36273 (2e-4 above the optimum): the
    # control measure no longer depends on the horizon length, and the objective is checked.
    res = refine(long_horizon(), tol=1e-7, control_tol=1e-3)
    err = abs(res.solution.objective - long_horizon_optimum()) / long_horizon_optimum()
    assert res.status in REFINEMENT_STATUSES
    assert not res.converged or err <= 1e-6, (res.status, err)
    if not res.converged:
        assert res.status in ("max_iter", "max_intervals")


@pytest.mark.parametrize("form, objective_tol", [("constant", 3e-5), ("linear", 1e-6)])
def test_long_horizon_refinement_reaches_the_optimum(form: str, objective_tol: float) -> None:
    # J converges as h^2 with constant controls and IPOPT's tol 1e-8 leaves ~1e-6 of J here,
    # so the constant form is checked to 3e-5; the converged J must be as close as promised
    # (measured 1.3e-5 constant, 2.3e-7 linear).
    res = refine(long_horizon(form), tol=1e-7, control_tol=1e-3, objective_tol=objective_tol, max_iter=30)
    assert res.converged, res.status
    j_star = long_horizon_optimum()
    errs = [abs(h.objective - j_star) / j_star for h in res.history]
    assert errs[-1] <= objective_tol < errs[0]
    assert res.checks and res.checks[-1].check and not any(h.check for h in res.history)
    # Every check before the last one found the objective still moving.
    assert all(c.objective_change > 0.75 * objective_tol for c in res.checks[:-1])


# --------------------------------------------------------------------------- chattering
def fuller(mesh: int = 20) -> OCP:
    """Fuller's problem: x'' = u, |u| <= 1, x(0) = 1, x'(0) = 0, min int_0^3 x^2 dt. The optimal
    control switches infinitely often before the state reaches the origin (near t = 2.3)."""
    return OCP(
        states=[State("x"), State("v")], controls=[Control("u", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[Phase("run", 3.0, mesh, initial={"x": 1.0, "v": 0.0}, lagrange=lambda x, u, p: x[0] ** 2)],
    )


def test_chattering_control_stops_refinement_with_its_status() -> None:
    steps = []
    res = refine(fuller(), tol=1e-7, control_tol=1e-4, max_iter=30, on_step=steps.append)
    assert res.status == "chattering" and not res.converged
    assert len(res.history) < 30  # stopped by the detection, not by the iteration limit
    # The last solves oscillate in several intervals and their control measure no longer halves.
    last = res.history[-3:]
    assert all(h.oscillating >= 3 for h in last)
    assert last[-1].max_control > 0.5 * last[0].max_control
    (err,) = res.errors
    assert np.count_nonzero(err.oscillating & (err.control > 1e-4)) >= 3


@pytest.mark.parametrize("form", ["constant", "linear"])
def test_a_bang_bang_switch_is_not_taken_for_chattering(form: str) -> None:
    # Smooth arcs (long horizon, Bryson-Denham) converge in the tests above.
    res = refine(double_integrator([1.0, 1.0, 1.3, 1.0], form=form), tol=1e-8, control_tol=1e-3,
                 max_iter=14, x0=[-1.0, 0.0])
    assert res.converged, res.status
