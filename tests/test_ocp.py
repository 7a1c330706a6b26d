"""fcopt.ocp on textbook problems with known optima.

IPOPT runs with its default tol = 1e-8 on the scaled NLP, so a discretisation that contains
the exact optimum reproduces it to ~1e-7 (measured 4e-8 on the double integrator); those
tests use 1e-6. Where the discretisation itself is inexact, the tests assert the error
falls under refinement at (at least) the rate theory gives, and a final accuracy.
IPOPT is silent by default (print_level 0, sb yes, print_time False in fcopt.ocp).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from fcopt.errors import InfeasibleError, InputError, OptionError
from fcopt.ocp import (
    OCP,
    BoundaryConstraint,
    Control,
    Duration,
    Guess,
    Parameter,
    PathConstraint,
    Phase,
    RuntimeParameter,
    State,
    refine,
)


def assert_series_close(t, actual, expected, *, atol: float, rtol: float = 0.0) -> None:
    """Time series agree: ``|a - e| <= atol + rtol |e|`` everywhere; the message names the worst time."""
    a = np.asarray(actual, dtype=float).reshape(len(t), -1)
    e = np.asarray(expected, dtype=float).reshape(len(t), -1)
    err = np.abs(a - e) / (atol + rtol * np.abs(e))
    i, j = np.unravel_index(np.argmax(err), err.shape)
    assert err[i, j] <= 1.0, (
        f"series differ at t={t[i]:.6g} (column {j}): {a[i, j]:.10g} vs {e[i, j]:.10g}, "
        f"{err[i, j]:.3g} x tolerance"
    )


# --------------------------------------------------------------------------- problems
def double_integrator(mesh=20, *, scheme="radau", form="constant", mode="per_interval") -> OCP:
    """Minimum time, |u| <= 1, rest to rest from x0 (runtime) to 0: T = 2 sqrt(|x0|)."""
    return OCP(
        states=[State("x", unit="m"), State("v", unit="m/s")],
        controls=[Control("u", unit="m/s2", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[Phase("move", Duration(lower=0.1, upper=10.0, guess=1.0), mesh,
                      runtime_initial=True, final={"x": 0.0, "v": 0.0})],
        objective=lambda s: s.duration("move"),
        scheme=scheme, control_form=form, duration_mode=mode,
    )


ELL = 1.0 / 9.0


def bryson_denham(mesh=10, *, form="constant", scheme="radau") -> OCP:
    """x'' = u, x(0)=0, v(0)=1, x(1)=0, v(1)=-1, x <= l, min 1/2 int u^2: J = 4/(9 l) = 4."""
    return OCP(
        states=[State("x", upper=ELL), State("v")],
        controls=[Control("u", ref=6.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[Phase("arc", 1.0, mesh, initial={"x": 0.0, "v": 1.0}, final={"x": 0.0, "v": -1.0},
                      lagrange=lambda x, u, p: 0.5 * u**2)],
        scheme=scheme, control_form=form,
    )


def lq(mesh=8, *, scheme="radau", form="constant") -> OCP:
    """x' = u, min 1/2 int (x^2 + u^2) over [0, 1], x(0) runtime: J = tanh(1) x0^2 / 2."""
    return OCP(
        states=[State("x")],
        controls=[Control("u")],
        dynamics=lambda x, u, p: u,
        phases=[Phase("lq", 1.0, mesh, runtime_initial=True,
                      lagrange=lambda x, u, p: 0.5 * (x**2 + u**2))],
        scheme=scheme, control_form=form,
    )


#: Weight of the first duration in :func:`measuring_run`'s objective: a tie-break (any wait at
#: rest before the thrust keeps T2) that makes T1 = 1 the unique optimum.
T1_WEIGHT = 0.01


def measuring_run(n1=10, n2=20, *, form="linear", mode="per_interval", scheme="radau") -> OCP:
    """Two phases: accelerate from rest (x >= 0, 0 <= u <= 1), then keep v >= 1 and x <= L.

    Maximising the second duration (less ``T1_WEIGHT`` x the first): full thrust until v = 1
    (T1 = 1, x = 0.5), then coast at v = 1, so T2 = L - 0.5. The speed bound is a boundary arc,
    as |dp| <= 50 Pa is in the Flow Comparator's measuring phase. (With u < 0 allowed while
    accelerating, the discrete optimum backs off between the nodes, where x >= 0 is not
    checked, and starts the second phase below x = 0.5: a local optimum per transcription.)
    """
    speed = PathConstraint("speed", lambda x, u, p: x[1], lower=1.0, unit="m/s")
    stroke = PathConstraint("stroke", lambda x, u, p: x[0] - p[0], upper=0.0, unit="m")
    return OCP(
        states=[State("x", lower=0.0), State("v")],
        controls=[Control("u", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[
            Phase("accel", Duration(lower=0.01, upper=5.0, guess=0.5), n1, initial={"x": 0.0, "v": 0.0},
                  bounds={"u": (0.0, 1.0)}),
            Phase("measure", Duration(lower=0.01, upper=20.0, guess=1.0), n2,
                  path=[speed, stroke], path_at_ends=True),
        ],
        parameters=[RuntimeParameter("L", unit="m", value=3.0)],
        objective=lambda s: -s.duration("measure") + T1_WEIGHT * s.duration("accel"),
        control_form=form, duration_mode=mode, scheme=scheme,
    )


# --------------------------------------------------------------------------- tests
@pytest.mark.parametrize("scheme", ["radau", "legendre"])
@pytest.mark.parametrize("mode", ["per_interval", "scalar"])
def test_min_time_double_integrator(scheme: str, mode: str) -> None:
    sol = double_integrator(20, scheme=scheme, mode=mode).build().solve(x0=[-1.0, 0.0])
    sol.require_success()
    # The switch at T/2 is a mesh point (20 intervals): the discrete optimum is exact.
    assert sol.durations[0] == pytest.approx(2.0, abs=1e-6)
    ph = sol.phase("move")
    assert_series_close(ph.control_time, ph.controls[:, 0],
                        np.where(ph.control_time < ph.t0 + 1.0, 1.0, -1.0), atol=1e-5)


def test_runtime_parameter_resolve_uses_the_same_solver() -> None:
    pb = double_integrator(20).build()
    solver = pb.solver
    for d in (1.0, 4.0, 0.25):
        sol = pb.solve(x0={"x": -d, "v": 0.0})
        assert sol.success
        assert sol.durations[0] == pytest.approx(2.0 * math.sqrt(d), abs=1e-6)
        assert sol.phase(0).states[0, 0] == pytest.approx(-d, abs=1e-9)
    assert pb.solver is solver  # nothing was rebuilt


def test_lq_matches_riccati_and_converges() -> None:
    j_exact = 0.5 * math.tanh(1.0)
    t = np.linspace(0.0, 1.0, 201)
    x_exact = np.cosh(1.0 - t) / math.cosh(1.0)
    for form, rate in (("constant", 3.5), ("linear", 12.0)):
        errs, xerrs = [], []
        for n in (4, 8, 16, 32):
            sol = lq(n, form=form).build().solve(x0=[1.0])
            assert sol.success
            errs.append(abs(sol.objective - j_exact))
            xerrs.append(np.abs(sol.state("lq", t)[:, 0] - x_exact).max())
        # Constant controls converge as h^2 (factor 4 per halving), linear ones as h^4 (16);
        # the asserted factors leave ~15 % for pre-asymptotic behaviour.
        ratios = np.array(errs[:-1]) / np.array(errs[1:])
        assert np.all(ratios > rate), (form, errs)
        assert np.all(np.diff(xerrs) < 0), (form, xerrs)
    # Finest linear run: 1.1e-10 measured; 1e-9 bounds it with margin and is far below
    # the constant-control error (2.4e-5).
    assert errs[-1] < 1e-9
    assert xerrs[-1] < 1e-6


def test_lq_runtime_initial_state_scales_the_optimum() -> None:
    pb = lq(16, form="linear").build()
    j1 = pb.solve(x0=[1.0]).objective
    j2 = pb.solve(x0=[2.0]).objective
    # Same discrete problem, quadratic in x0: exact up to IPOPT's tol.
    assert j2 == pytest.approx(4.0 * j1, rel=1e-7)
    assert j1 == pytest.approx(0.5 * math.tanh(1.0), rel=1e-7)


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_bryson_denham_converges_under_uniform_refinement(scheme: str) -> None:
    errs = []
    for n in (10, 20, 40):
        sol = bryson_denham(n, scheme=scheme).build().solve()
        assert sol.success
        errs.append(sol.objective - 4.0 / (9.0 * ELL))
    # Piecewise-constant u approximates the linear optimal u on the arcs: O(h^2).
    assert all(e > 0 for e in errs)  # the discretisation cannot beat the true optimum here
    assert errs[0] / errs[1] > 3.5 and errs[1] / errs[2] > 3.5, errs
    assert errs[-1] < 6e-3


def test_bryson_denham_exact_with_linear_controls_on_junction_mesh() -> None:
    # Junctions at t = 3l = 1/3 and 2/3 are mesh points with 9 intervals and u is linear
    # on every arc, so piecewise-linear controls represent the optimum exactly.
    sol = bryson_denham(9, form="linear").build().solve()
    assert sol.success
    assert sol.objective == pytest.approx(4.0, abs=1e-6)
    t = np.linspace(0.0, 1.0, 91)
    u_exact = np.where(t < 1 / 3, -2 / (3 * ELL) * (1 - t / (3 * ELL)),
                       np.where(t > 2 / 3, -2 / (3 * ELL) * (1 - (1 - t) / (3 * ELL)), 0.0))
    # u enters J only quadratically, so IPOPT's 1e-8 on J leaves u loose to ~sqrt(1e-8) = 1e-4
    # per unit of J's curvature (measured 5e-4 on the boundary arc); 1e-3 is 0.02 % of max|u|.
    assert_series_close(t, sol.control("arc", t)[:, 0], u_exact, atol=1e-3)
    x = sol.state("arc", t)[:, 0]
    assert x.max() <= ELL + 1e-7


@pytest.mark.parametrize("form, scheme", [("linear", "radau"), ("constant", "radau"), ("linear", "legendre")])
def test_two_phase_maximise_second_duration(form: str, scheme: str) -> None:
    pb = measuring_run(form=form, scheme=scheme).build()
    solver = pb.solver
    guess = None
    for L in (3.0, 5.0):
        sol = pb.solve(params={"L": L}, guess=guess)
        assert sol.success
        t2 = sol.durations[1]
        # The control link makes u continuous at the switch (the optimum jumps 1 -> 0), so v
        # overshoots after it and the discrete T2 lies below L - 0.5 by less than one
        # interval of the measuring phase (measured gaps 0.005-0.046 vs h = 0.12-0.22).
        gap = (L - 0.5) - t2
        assert 0.0 < gap < t2 / 20
        ph = sol.phase("measure")
        assert ph.states[:, 1].min() >= 1.0 - 1e-7  # speed bound at every node
        half = ph.node_time.size // 2
        assert_series_close(ph.node_time[half:], ph.states[half:, 1], np.ones(ph.node_time.size - half),
                            atol=1e-5)  # coasting at the bound: the boundary arc
        assert any(r.label.name == "speed" and r.label.phase == "measure" for r in sol.active(1e-6))
        # Full thrust while accelerating: the control's upper bound is active there.
        thrust = [r for r in sol.active_bounds(1e-6) if r.label.phase == "accel" and r.label.name == "control"]
        assert thrust and all(r.value == pytest.approx(1.0, abs=1e-6) for r in thrust)
        guess = sol
    assert pb.solver is solver


@pytest.mark.parametrize("form, scheme", [("linear", "radau"), ("constant", "radau"), ("linear", "legendre")])
def test_path_at_ends_checks_each_point_once(form: str, scheme: str) -> None:
    # Where a path row is evaluated, as (interval + tau) in the phase: a Radau interval's start
    # is the previous interval's last collocation point; with a linear control that is one
    # point (same state, same control) and a second row there would duplicate the first.
    n2 = 6
    pb = measuring_run(n2=n2, form=form, scheme=scheme).build()
    c = pb.collocation
    tau = np.append(c.nodes, 1.0)          # node d + 1: Gauss's phase end
    rows = pb.constraints.rows("speed", phase="measure")
    at = pb.constraints.interval[rows] + tau[pb.constraints.node[rows]]
    assert at.min() == 0.0 and at.max() == pytest.approx(n2)     # the phase's start and end
    d = c.degree
    if form == "linear" and scheme == "radau":
        assert np.unique(at).size == at.size == n2 * d + 1
    else:
        # Gauss: the starts are no collocation points; piecewise constant: the control jumps there
        assert at.size == n2 * (d + 1) + (0 if c.end_is_node else 1)


def test_two_phase_refinement_converges_to_the_kinematic_bound() -> None:
    res = refine(measuring_run(form="constant"), tol=1e-6, path_tol=1e-6, control_tol=1e-3, max_iter=8)
    gaps = [2.5 + h.objective - T1_WEIGHT for h in res.history]  # L - 0.5 - T2 + w (T1 - 1) >= 0
    assert all(h.success for h in res.history)
    assert all(g > -1e-7 for g in gaps)
    assert all(a > b for a, b in itertools.pairwise(gaps)), gaps
    assert gaps[-1] < 2e-5 and gaps[-1] < gaps[0] / 100


def test_per_interval_durations_are_equal_and_banded() -> None:
    pi = measuring_run(mode="per_interval").build()
    sc = measuring_run(mode="scalar").build()
    # One duration variable per interval, linked by N - 1 equalities per phase.
    extra = (10 - 1) + (20 - 1)
    assert pi.n_variables - sc.n_variables == extra
    assert pi.n_constraints - sc.n_constraints == extra
    assert len(pi.constraints.rows("duration_link")) == extra
    a, b = pi.solve(), sc.solve()
    assert a.success and b.success
    assert a.durations == pytest.approx(b.durations, abs=1e-6)
    T = a.x[pi.grid.phases[1].offset_t:pi.grid.phases[1].offset_t + 20]
    assert np.ptp(T) < 1e-8


def test_static_parameter_optimum() -> None:
    # x' = k - x, x(0) = 0, min int_0^2 (x - 1)^2: k* = A / B in closed form.
    T = 2.0
    a = T - (1 - math.exp(-T))
    b = T - 2 * (1 - math.exp(-T)) + (1 - math.exp(-2 * T)) / 2
    errs = []
    for n in (4, 8):
        ocp = OCP(
            states=[State("x")], controls=[],
            dynamics=lambda x, u, p: p[0] - x,
            phases=[Phase("fit", T, n, initial={"x": 0.0}, lagrange=lambda x, u, p: (x - 1) ** 2)],
            parameters=[Parameter("gain", lower=0.0, upper=10.0, guess=1.0)],
        )
        sol = ocp.build().solve()
        assert sol.success
        errs.append(abs(sol.parameters["gain"] - a / b))
    # Radau-3 is O(h^5) in the parameter here: measured 1.1e-6 -> 4.2e-8.
    assert errs[1] < errs[0] / 10 and errs[1] < 1e-7


def test_slew_limit_active_and_optimum_exact() -> None:
    # x' = u, u(0) = 0, |u| <= 1, |du/dt| <= 2, reach x = 1.75 in minimum time:
    # u = min(2t, 1), T = 1.75 + 1/(2*2) = 2; the knee t = 0.5 is the mesh point 2/8 of T.
    ocp = OCP(
        states=[State("x")],
        controls=[Control("u", lower=-1.0, upper=1.0, rate=2.0)],
        dynamics=lambda x, u, p: u,
        phases=[Phase("ramp", Duration(lower=0.5, upper=10.0, guess=3.0), 8,
                      initial={"x": 0.0, "u": 0.0}, final={"x": 1.75})],
        objective=lambda s: s.duration(0), control_form="linear",
    )
    sol = ocp.build().solve()
    assert sol.success
    assert sol.durations[0] == pytest.approx(2.0, abs=1e-6)
    ph = sol.phase(0)
    rate = np.abs(np.diff(ph.controls[:, 0]) / np.diff(ph.mesh_time))
    assert rate.max() <= 2.0 * (1 + 1e-7)
    assert rate[:2] == pytest.approx([2.0, 2.0], abs=1e-6)
    active = {(r.label.name, r.label.interval) for r in sol.active(1e-6)}
    assert {("slew_upper", 0), ("slew_upper", 1)} <= active


def test_time_dependent_dynamics_across_phases() -> None:
    # x' = t over two fixed phases [0, 1] and [1, 3]: x(3) = 4.5; Radau-3 integrates t exactly.
    ocp = OCP(
        states=[State("x")], controls=[],
        dynamics=lambda x, u, p, t: t,
        phases=[Phase("a", 1.0, 2, initial={"x": 0.0}), Phase("b", 2.0, 3)],
        objective=lambda s: s.final("b", "x"),
    )
    sol = ocp.build().solve()
    assert sol.success
    t = np.linspace(0.0, 3.0, 31)
    assert_series_close(t, sol.value(t)[0][:, 0], t**2 / 2, atol=1e-10)


def test_boundary_constraint_and_mayer_on_states() -> None:
    # Double integrator in fixed time 2 from rest, maximise x(2) with x(2) + v(2) = 1.5
    # via a boundary constraint: u = 1 then -1; known: x(2) = 1.5 - v(2).
    ocp = OCP(
        states=[State("x"), State("v")],
        controls=[Control("u", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[Phase("p", 2.0, 40, initial={"x": 0.0, "v": 0.0})],
        boundary=[BoundaryConstraint("sum", lambda s: s.final("p", "x") + s.final("p", "v"),
                                     lower=1.5, upper=1.5)],
        objective=lambda s: -s.final("p", "x"),
    )
    sol = ocp.build().solve()
    assert sol.success
    xf, vf = sol.phase("p").states[-1]
    assert xf + vf == pytest.approx(1.5, abs=1e-7)
    # Bang-bang with switch t_s: v = 2 t_s - 2, x = -t_s^2 + 4 t_s - 2; x + v = 1.5 gives
    # t_s^2 - 6 t_s + 5.5 = 0 -> t_s = 3 - sqrt(3.5) and x(2) from it.
    ts = 3.0 - math.sqrt(3.5)
    assert xf == pytest.approx(-(ts**2) + 4 * ts - 2, abs=2e-3)  # switch inside an interval: O(h^2)
    assert len(sol.constraints.rows("sum")) == 1


def test_infeasible_problem_is_reported_by_label() -> None:
    # Rest to rest over 10 m in 1 s with |u| <= 1 (at most 0.25 m possible).
    ocp = OCP(
        states=[State("x"), State("v")],
        controls=[Control("u", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(x[1], u),
        phases=[Phase("move", 1.0, 10, initial={"x": 0.0, "v": 0.0}, final={"x": 10.0, "v": 0.0})],
        objective=lambda s: s.final("move", "v") ** 2,
    )
    sol = ocp.build().solve()
    assert not sol.success
    assert sol.stats.infeasible
    worst = sol.violations(3)
    assert len(worst) == 3 and worst[0].violation > 0.1
    assert worst[0].label.phase == "move"
    assert worst[0].label.name == "defect" and worst[0].label.component in ("x", "v")
    assert 0 <= worst[0].label.interval < 10
    assert "move: defect" in sol.report()
    with pytest.raises(InfeasibleError, match="defect"):
        sol.require_success()


def test_guess_from_solution_reproduces_it_on_the_same_mesh() -> None:
    pb = measuring_run().build()
    sol = pb.solve()
    w = pb.initial_guess(sol)
    # Interpolating the collocation polynomials at their own nodes is exact.
    np.testing.assert_allclose(w, sol.x, rtol=0, atol=1e-12)
    warm = pb.solve(guess=sol)
    assert warm.success
    assert warm.stats.iterations < sol.stats.iterations


def test_warm_start_onto_a_finer_mesh_and_callable_guess() -> None:
    coarse = bryson_denham(10, form="linear").build().solve()
    fine_pb = bryson_denham(30, form="linear").build()
    warm = fine_pb.solve(guess=coarse)
    assert warm.success
    cold = fine_pb.solve()
    assert warm.objective == pytest.approx(cold.objective, abs=1e-7)
    fn = fine_pb.solve(guess=lambda t: (coarse.state(0, t), coarse.control(0, t)))
    assert fn.objective == pytest.approx(cold.objective, abs=1e-7)
    g = fine_pb.solve(guess=Guess(trajectory=lambda t: ([0.0, 1.0 - 2.0 * t], [0.0])))
    assert g.objective == pytest.approx(cold.objective, abs=1e-7)


def test_dense_interpolation_matches_node_values() -> None:
    sol = double_integrator(12, scheme="legendre").build().solve(x0=[-1.0, 0.0])
    ph = sol.phase(0)
    np.testing.assert_allclose(ph.state(ph.node_time[:-1]), ph.states[:-1], atol=1e-12)
    x, u = sol.value(0.3)
    assert x.shape == (2,) and u.shape == (1,)
    assert x == pytest.approx([-1.0 + 0.045, 0.3], abs=1e-6)  # u = 1: x = -1 + t^2/2


# --------------------------------------------------------------------------- input checks
def test_declaration_errors_name_the_problem() -> None:
    with pytest.raises(InputError, match="lower"):
        State("x", lower=1.0, upper=0.0)
    with pytest.raises(InputError, match="ref"):
        State("x", ref=1.0, ref0=1.0)
    with pytest.raises(InputError, match="rate"):
        Control("u", rate=-1.0)
    with pytest.raises(InputError, match="mesh"):
        Phase("p", 1.0, [0.5, -0.5])
    with pytest.raises(InputError, match="duplicate"):
        OCP([State("x"), State("x")], [], lambda x, u, p: x, [Phase("p", 1.0)], objective=lambda s: 0)
    with pytest.raises(InputError, match="unknown names"):
        OCP([State("x")], [], lambda x, u, p: x, [Phase("p", 1.0, final={"y": 1.0})], objective=lambda s: 0)
    with pytest.raises(InputError, match="objective"):
        OCP([State("x")], [], lambda x, u, p: x, [Phase("p", 1.0)])
    with pytest.raises(OptionError, match="control_form"):
        OCP([State("x")], [], lambda x, u, p: x, [Phase("p", 1.0)], objective=lambda s: 0,
            control_form="cubic")
    with pytest.raises(InputError, match="returns 2 values"):
        OCP([State("x")], [], lambda x, u, p: ca.vertcat(x, x), [Phase("p", 1.0)],
            objective=lambda s: 0).build()


def test_solve_argument_errors() -> None:
    pb = measuring_run().build()
    with pytest.raises(InputError, match="unknown runtime"):
        pb.solve(params={"Lx": 1.0})
    with pytest.raises(InputError, match="no phase has runtime_initial"):
        pb.solve(x0=[0.0, 0.0])
    with pytest.raises(InputError, match="guess"):
        pb.solve(guess=42)
    pd = double_integrator(4).build()
    with pytest.raises(InputError, match="x0 must have 2"):
        pd.solve(x0=[1.0])
    with pytest.raises(InputError, match="no value"):
        pd.solve()


def test_phase_dynamics_override_and_partial_link() -> None:
    # Phase a: x' = v, v' = 0 from (0, 1) for 1 s -> x = 1. Phase b links x only, restarts
    # with v = 2 and its own dynamics x' = 2 v for 1 s -> x = 1 + 4 = 5.
    ocp = OCP(
        states=[State("x"), State("v")], controls=[],
        dynamics=lambda x, u, p: ca.vertcat(x[1], 0),
        phases=[
            Phase("a", 1.0, 3, initial={"x": 0.0, "v": 1.0}),
            Phase("b", 1.0, 3, initial={"v": 2.0}, link_states=["x"],
                  dynamics=lambda x, u, p: ca.vertcat(2 * x[1], 0)),
        ],
        objective=lambda s: s.final("b", "x"),
    )
    pb = ocp.build()
    assert len(pb.constraints.rows("link_state")) == 1
    sol = pb.solve()
    assert sol.success
    a, b = sol.phases
    assert b.states[0] == pytest.approx([1.0, 2.0], abs=1e-9)
    assert b.states[-1, 0] == pytest.approx(5.0, abs=1e-9)
    assert a.states[-1, 1] == pytest.approx(1.0, abs=1e-9)


def test_maximize_reports_the_objective_with_its_sign() -> None:
    minimised = measuring_run()  # objective -T2 + w T1
    maximised = replace(minimised, objective=lambda s: s.duration("measure") - T1_WEIGHT * s.duration("accel"),
                        maximize=True)
    a, b = minimised.build().solve(), maximised.build().solve()
    assert a.success and b.success
    assert b.objective == pytest.approx(b.durations[1] - T1_WEIGHT * b.durations[0], rel=1e-12)  # J, not -J
    # The same NLP up to the sign of its objective: the same iterates.
    assert b.objective == pytest.approx(-a.objective, rel=1e-9)
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
    res = refine(maximised, tol=1e-6, max_iter=2, objective_tol=None)
    assert all(h.objective > 0 for h in res.history)
    with pytest.raises(InputError, match="maximize"):
        replace(minimised, objective_ref=-1.0)


def test_default_guess_runs_free_final_states_to_the_middle_of_their_bounds() -> None:
    ocp = OCP(
        states=[State("x", lower=0.0, upper=4.0), State("y"), State("z", lower=-1.0, upper=1.0, ref=2.0)],
        controls=[Control("u", lower=-1.0, upper=1.0)],
        dynamics=lambda x, u, p: ca.vertcat(u, x[0], 0),
        phases=[Phase("a", 1.0, 4, initial={"x": 1.0, "y": 2.0}, final={"z": 0.5}),
                Phase("b", 1.0, 4, bounds={"x": (0.0, 2.0)}, link_states=["x", "z"])],
        objective=lambda s: s.final("b", "y"),
    )
    tr = ocp.build()
    w = tr.initial_guess(None)
    (a, b) = (tr.grid.phases[i] for i in (0, 1))
    Xa = a.split(w, 3, 1)[0] * tr.state_scale[:, None]
    Xb = b.split(w, 3, 1)[0] * tr.state_scale[:, None]
    # Phase a: x from its initial value to the middle of [0, 4]; y unbounded, held; z from
    # its default guess 0 to its final target.
    np.testing.assert_allclose(Xa[:, 0], [1.0, 2.0, 0.0])
    np.testing.assert_allclose(Xa[:, -1], [2.0, 2.0, 0.5])
    np.testing.assert_allclose(Xa[0], 1.0 + a.node_fraction)  # linear in time
    # Phase b: linked x and z start where phase a's guess ended, run to the middle of the
    # phase's bounds; y (not linked, no initial value) starts at its default guess.
    np.testing.assert_allclose(Xb[:, 0], [2.0, 0.0, 0.5])
    np.testing.assert_allclose(Xb[:, -1], [1.0, 0.0, 0.0])


def test_docs_example_runs() -> None:
    # docs/ocp.md promises a worked example that runs; execute its python blocks in order.
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "ocp.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert blocks, "docs/ocp.md has no python blocks"
    namespace: dict = {}
    for code in blocks:
        exec(compile(code, "docs/ocp.md", "exec"), namespace)  # noqa: S102 - our own docs
