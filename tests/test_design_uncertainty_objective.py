"""The differentiable u(f) of fcopt.design.uncertainty_objective against the calibration's budget."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from fcopt.calibration import CalibrationRecord, Instruments, TurbineMeter, calibrate_record
from fcopt.calibration.reduction import Corrections
from fcopt.design.uncertainty_objective import EDGE_OUTPUTS, UncertaintyBudget, WindowFigures

ROOT = Path(__file__).resolve().parents[1]


def _problem(*overrides):
    from fcopt.problem import load_problem

    return load_problem(ROOT / "problems" / "prototype-116.toml",
                        overrides=["grid.cells_per_volume=2", "grid.cells_pipe=2", *overrides])


@pytest.fixture(scope="module")
def baseline_record():
    """A calibration record of the coarse 116 m3/h baseline (dp crosses from the start-up into the band)."""
    from fcopt.calibration import ProfileSource
    from fcopt.calibration.profiles import simulate_for_calibration

    prob = _problem()
    sim = simulate_for_calibration(prob, ProfileSource(prob).resolve("baseline").schedule)
    return prob, CalibrationRecord.from_simulation(sim)


@pytest.mark.parametrize("leakage", ["dp", "sensor"])
def test_differentiable_u_f_equals_the_calibration_budget(baseline_record, leakage):
    prob, rec = baseline_record
    corrections = Corrections(leakage=leakage)
    res = calibrate_record(rec, TurbineMeter.from_problem(prob), Instruments.from_problem(prob), corrections,
                           mc_max_draws=10000)
    tr = res.evaluation.readings.triggers
    budget = UncertaintyBudget(prob, corrections)
    fig = budget.figures_from_record(rec, tr.start_s, tr.end_s)
    # The figures read the true meter volume where the budget reads the rotor's pulses: the
    # sensitivities carry a factor 1 + f, and f is +3e-3 on this record (the rotor's lag). The
    # window's p and T means from the edges and the pulse edges at the triggers change only the
    # small noise terms. 1 % bounds both; a wrong formula (a missing term, a factor 2 in a
    # sensitivity, the leak law's slope) moves u(f) or a contribution by far more.
    assert budget.u_f(fig) == pytest.approx(res.gum.u_f, rel=1e-2)
    contributions = budget.contributions(fig)
    # contributions below 1 % of u(f) are left out: on this window the integrated law nearly
    # cancels (dp changes sign), and the noise of the budget's Δp readings moves such a sum
    for row in res.gum.rows:
        if row.contribution > 1e-2 * res.gum.u_f:
            assert contributions[row.quantity] == pytest.approx(row.contribution, rel=1e-2), row.quantity
    assert set(contributions) == {r.quantity for r in res.gum.rows}


def _figure_vector(budget: UncertaintyBudget, fig: WindowFigures):
    names = (["t_start_s", "t_end_s", "meter_volume_m3"] + [n for pair in EDGE_OUTPUTS.values() for n in pair]
             + list(budget.integral_names))
    values = np.array([fig.t_start_s, fig.t_end_s, fig.meter_volume_m3] + [fig.edges[n] for pair in
                      EDGE_OUTPUTS.values() for n in pair] + [fig.integrals[n] for n in budget.integral_names])
    x = ca.SX.sym("fig", len(names))
    k = {n: x[i] for i, n in enumerate(names)}
    sym = WindowFigures(t_start_s=k["t_start_s"], t_end_s=k["t_end_s"], meter_volume_m3=k["meter_volume_m3"],
                        edges={n: k[n] for pair in EDGE_OUTPUTS.values() for n in pair},
                        integrals={n: k[n] for n in budget.integral_names})
    return names, values, x, sym


def test_gradient_of_u_f_squared_equals_finite_differences(baseline_record):
    prob, rec = baseline_record
    budget = UncertaintyBudget(prob)
    tr_start, tr_end = rec.window_start_s, rec.window_end_s
    fig = budget.figures_from_record(rec, tr_start, tr_end)
    names, x0, x, sym = _figure_vector(budget, fig)
    _, var = budget.variance(sym)
    fun = ca.Function("u2", [x], [var])
    grad = ca.Function("du2", [x], [ca.gradient(var, x)])
    g = np.asarray(grad(x0)).ravel()
    v0 = float(fun(x0))
    assert v0 == pytest.approx(budget.u_f(fig) ** 2, rel=1e-12)
    checked = 0
    for i, name in enumerate(names):
        # central differences at three steps: truncation falls as h^2 (the budget is smooth),
        # rounding grows as 1/h; the best of the three is within 1e-6 of an exact gradient
        # (measured: <= 1.3e-7), a wrong derivative is off by far more at every step
        errors = []
        for rel in (1e-4, 1e-5, 1e-6):
            h = rel * max(abs(x0[i]), 1e-3)
            up, down = x0.copy(), x0.copy()
            up[i] += h
            down[i] -= h
            fd = (float(fun(up)) - float(fun(down))) / (2 * h)
            errors.append(abs(fd - g[i]) / max(abs(g[i]), 1e-300))
        assert min(errors) < 1e-6, (name, errors)
        checked += abs(g[i]) * max(abs(x0[i]), 1e-3) > 1e-3 * v0
    # the figures that set u(f) on this window: the leak integrals and the window's length
    assert checked >= 5


def test_u_f_falls_with_the_leak_it_integrates(baseline_record):
    """The leak coefficients' contribution scales with the integrated law, the Δp zero's with its slope."""
    prob, rec = baseline_record
    budget = UncertaintyBudget(prob)
    fig = budget.figures_from_record(rec, rec.window_start_s, rec.window_end_s)
    base = budget.contributions(fig)
    halved = {**fig.integrals, "leak_a_sum": 0.5 * fig.integrals["leak_a_sum"],
              "leak_a_slope": 0.5 * fig.integrals["leak_a_slope"], "leak_b_slope": 0.5 * fig.integrals["leak_b_slope"]}
    c = budget.contributions(WindowFigures(fig.t_start_s, fig.t_end_s, fig.edges, fig.meter_volume_m3, halved))
    assert c["leak_a"] == pytest.approx(0.5 * base["leak_a"], rel=1e-3)
    assert c["dp_offset"] == pytest.approx(0.5 * base["dp_offset"], rel=1e-3)
    assert c["leak_b"] == pytest.approx(base["leak_b"], rel=1e-3)


# ---- the optimum ----------------------------------------------------------------------------------

#: A small collocation problem: coarse meshes (the measuring phase in ~0.25 s intervals).
SMALL_MESH = {"intervals_release": 10, "intervals_accelerate": 5, "intervals_measure_min": 20,
              "measure_interval_s": 0.25, "measure_start_intervals": 6}


@pytest.mark.slow
def test_uncertainty_optimum_lowers_the_models_u_f_on_a_small_problem():
    from fcopt.design.session import CollocationSession

    prob = _problem()
    session = CollocationSession(prob, objective="uncertainty", **SMALL_MESH)
    res = session.first()
    st = res.stats
    assert st["objective"] == "uncertainty"
    # a descent from the time optimum under the same constraints: the model's u(f) can only fall
    assert st["predicted_u_f"] < st["time_stage"]["predicted_u_f"]
    # and the model's u(f) of a solution is the budget evaluated on that solution's figures
    fig = session.mt.solution_figures(session.sol)
    assert st["predicted_u_f"] == pytest.approx(session.mt.budget.u_f(fig), rel=1e-12)
    from fcopt.design.uncertainty_objective import U_REF
    assert (st["predicted_u_f"] / U_REF) ** 2 == pytest.approx(session.sol.objective, rel=1e-6)
    # a kept iterate (IPOPT unconverged) is feasible and below the start
    for row in st["unconverged_iterates"]:
        if row["usable"]:
            assert row["max_violation"] <= 1e-6 and row["objective"] < (st["time_stage"]["predicted_u_f"] / U_REF) ** 2


@pytest.mark.slow
def test_verified_uncertainty_optimum_calibrates_no_worse_than_the_time_optimum():
    """The issue's criterion, end to end: u(f) by `fcopt calibrate` of both verified optima."""
    from fcopt.design.optimize import calibrate_profile, optimize_problem

    prob = _problem()
    time_opt = optimize_problem(prob, options=SMALL_MESH)
    u_opt = optimize_problem(prob, options={**SMALL_MESH, "objective": "uncertainty"})
    assert time_opt.verified and u_opt.verified
    assert u_opt.objective == "uncertainty" and u_opt.summary()["objective"] == "uncertainty"
    time_cal = calibrate_profile(prob, time_opt.profile_position, "time optimum")
    assert u_opt.calibration["u_f"] <= time_cal["u_f"]


def test_cli_refuses_the_uncertainty_objective_with_the_shape_search(tmp_path):
    from typer.testing import CliRunner

    from fcopt.cli import app

    res = CliRunner().invoke(app, ["optimize", str(ROOT / "problems" / "prototype-116.toml"), "--method", "shooting",
                                   "--objective", "uncertainty", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "--objective uncertainty" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()
    bad = CliRunner().invoke(app, ["optimize", str(ROOT / "problems" / "prototype-116.toml"), "--objective", "cost"])
    assert bad.exit_code == 2


def test_settings_refuse_an_unknown_objective():
    from fcopt.design.collocation import CollocationSettings
    from fcopt.errors import OptionError

    assert CollocationSettings().objective == "time"
    with pytest.raises(OptionError, match="objective"):
        CollocationSettings.from_options({"objective": "cost"})


def _phase(scheme: str, mesh_time):
    """The node layout of one phase (what quadrature_states reads), without a solve."""
    from types import SimpleNamespace

    from fcopt.ocp.collocation import collocation

    c = collocation(3, scheme)
    mesh_time = np.asarray(mesh_time, dtype=float)
    h = np.diff(mesh_time)
    taus = c.nodes if c.end_is_node else np.r_[c.nodes, 1.0]
    step = c.degree if c.end_is_node else c.degree + 1
    # per interval: its collocation points (and, for Gauss-Legendre, its end); the interval's
    # start is the previous one's last node
    t = [mesh_time[0]]
    for k in range(h.size):
        t += list(mesh_time[k] + taus[1:] * h[k])
    ph = SimpleNamespace(collocation=c, mesh_time=mesh_time, n_intervals=h.size, node_time=np.asarray(t))
    assert ph.node_time.size == h.size * step + 1
    return ph


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_quadrature_states_solve_the_collocation_defects(scheme):
    """The warm start's integral states: the transcription's own equations, not a trapezoidal sum."""
    from fcopt.design.collocation import quadrature_states

    ph = _phase(scheme, [0.0, 0.3, 0.35, 1.0, 2.2])
    c, d = ph.collocation, ph.collocation.degree
    step = d if c.end_is_node else d + 1
    t = ph.node_time
    # a polynomial of degree d - 1 is interpolated exactly by the d collocation points, so the
    # collocation integral is exact: z = z0 + t^3 / 3 (rounding only)
    g = np.column_stack([t ** 2, np.exp(-t / 0.05)])
    z = quadrature_states(ph, g, np.array([1.0, 0.0]))
    assert z[:, 0] == pytest.approx(1.0 + t ** 3 / 3.0, abs=1e-13)
    # a sharp integrand (what the leak law's slope is at dp = 0): not integrated exactly, but the
    # defects diff @ Z - h g vanish on every interval, which a trapezoidal sum misses by far
    h = np.diff(ph.mesh_time)
    for k in range(ph.n_intervals):
        block = z[k * step:k * step + d + 1]
        defect = c.diff @ block - h[k] * g[k * step + 1:k * step + d + 1]
        assert np.max(np.abs(defect)) < 1e-14
        if not c.end_is_node:   # the interval's end node is its polynomial's end value
            assert z[k * step + d + 1] == pytest.approx(c.end @ block, abs=1e-15)
    trapezoid = np.r_[0.0, np.cumsum(0.5 * (g[1:, 1] + g[:-1, 1]) * np.diff(t))]
    block = trapezoid[:d + 1]
    assert np.max(np.abs(c.diff @ block - h[0] * g[1:d + 1, 1])) > 1e-3


def test_an_unconverged_u_f_solve_keeps_the_best_feasible_iterate_below_the_start():
    """The session's choice when IPOPT stops short (stand-ins for the solutions: the rule only)."""
    from types import SimpleNamespace

    from fcopt.design.collocation import ACCEPT_VIOLATION
    from fcopt.design.session import CollocationSession

    def solution(objective, violation, success=False):
        return SimpleNamespace(objective=objective, max_violation=violation,
                               stats=SimpleNamespace(success=success, status="Maximum_Iterations_Exceeded"))

    def pick(last, best, objective="uncertainty"):
        session = CollocationSession.__new__(CollocationSession)
        session.settings = SimpleNamespace(objective=objective)
        session.start_objective, session.accepted, session.refinements = 1.0, [], 0
        session.best_iterate, session.best_iterate_number = best, (280 if best is not None else None)
        return session._pick(last), session.accepted

    converged = solution(0.9, 0.0, success=True)
    assert pick(converged, None)[0] is converged
    # the last iterate infeasible, an earlier feasible one lower than the start: the earlier one
    early = solution(0.15, 0.1 * ACCEPT_VIOLATION)
    chosen, rows = pick(solution(0.14, 5e-4), early)
    assert chosen is early and [r["usable"] for r in rows] == [False, True] and rows[1]["iteration"] == 280
    # both feasible: the lower objective
    last = solution(0.12, 0.0)
    assert pick(last, early)[0] is last
    # feasible but not below the start, or below it but infeasible: nothing is kept
    assert pick(solution(1.2, 0.0), solution(1.1, 0.0))[0] is None
    assert pick(solution(0.5, 2 * ACCEPT_VIOLATION), None)[0] is None
    # the time problem keeps no unconverged iterate
    assert pick(solution(-5.0, 0.0), None, objective="time")[0] is None
