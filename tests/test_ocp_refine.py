"""Mesh refinement of fcopt.ocp: errors must fall under refinement to a stated accuracy.

Every test asserts a monotone decrease of the true error (known optimum) along the
refinement history and a final accuracy; the final accuracies sit a factor 2-10 above the
measured values so that a change in IPOPT's path does not flip them, yet well below the
first iterate's error, so a refinement that does nothing fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcopt.errors import InputError
from fcopt.ocp import OCP, Parameter, Phase, State, mesh_errors, refine
from fcopt.ocp.refine import MeshError, split_mesh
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
    assert all(a > b for a, b in zip(defects, defects[1:])), defects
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
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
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
    res = refine(bryson_denham(8, form=form), tol=1e-6, path_tol=1e-6, control_tol=1e-3, max_iter=8)
    assert res.converged
    errs = [abs(h.objective - 4.0 / (9.0 * ELL)) for h in res.history]
    paths = [h.max_path for h in res.history]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert paths[-1] <= 1e-6 < paths[0]
    # Measured final errors: 2.2e-3 (constant, O(h^2)) and 5.5e-6 (linear).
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
