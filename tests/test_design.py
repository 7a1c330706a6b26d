"""The measuring-time design problem: baselines, bound, shapes, shooting, verification."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fcopt.cli import app
from fcopt.design.baselines import best_constant_voltage, kinematic_bound
from fcopt.design.optimize import optimize_problem
from fcopt.design.runs import RigSimulations
from fcopt.design.shapes import PeakReturnRamp
from fcopt.design.verification import position_profile
from fcopt.errors import OptionError
from fcopt.simulate import read_voltage_profile

ROOT = Path(__file__).resolve().parents[1]
P116 = str(ROOT / "problems" / "prototype-116.toml")


@pytest.fixture(scope="module")
def runs_116(problem_116):
    return RigSimulations(problem_116)


@pytest.mark.parametrize("shape", [(3.821, 0.452, 0.535, 1.795, 0.0402), (2.8, 0.4, 0.9, 1.95, 0.04),
                                   (1.5, 0.4, 0.9, 1.95, -0.04)])
def test_shape_profile_knots_are_exact(shape):
    """The piecewise-linear knots reproduce the closed form everywhere (rounding only)."""
    prof = PeakReturnRamp(*shape, slew_rate_v_per_s=10.0)
    t = np.linspace(0.0, 8.0, 20001)
    exact = prof.voltage_at(t)
    assert np.max(np.abs(prof.to_profile(8.0).voltage_at(t, None) - exact)) < 1e-12
    # slew-limited: no slope steeper than the inverter allows
    assert np.max(np.abs(np.diff(exact) / np.diff(t))) <= 10.0 + 1e-9


def test_best_constant_and_bound(runs_116, baseline_116):
    best = best_constant_voltage(runs_116)
    assert best.measuring_time_s >= baseline_116.measuring_time_s - 1e-9
    assert runs_116.problem.inverter.min_voltage_v <= best.voltage_v <= runs_116.problem.inverter.max_voltage_v
    # the reported best is one of the evaluated points and the largest of them
    assert best.measuring_time_s == max(e.measuring_time_s for e in best.evaluations if not e.scan)
    bound = kinematic_bound(runs_116)
    prob = runs_116.problem
    assert prob.cylinder.start_position_m < bound.accel_position_m < 1.0
    assert bound.bound_s == pytest.approx((prob.cylinder.end_of_measurement_m - bound.accel_position_m)
                                          / bound.gas_velocity_m_per_s, rel=1e-12)
    assert bound.bound_with_leak_s > bound.bound_s
    assert best.measuring_time_s < bound.bound_s


def test_position_profile_reproduces_time_profile(runs_116):
    """Driving the inverter by piston position reproduces the run driven by time (0.2 %)."""
    shape = PeakReturnRamp(2.436, 0.45, 0.55, 1.836, 0.04, 10.0).to_profile(8.0)
    by_time = runs_116.run(shape)
    by_pos = runs_116.run(position_profile(by_time))
    assert by_time.measuring_time_s > 3.0
    assert by_pos.measuring_time_s == pytest.approx(by_time.measuring_time_s, rel=2e-3)


def test_shooting_improves_and_verifies(problem_116):
    """A short shooting search beats its start and the best constant; verification passes."""
    res = optimize_problem(problem_116, method="shooting", options={"max_simulations": 40})
    assert res.verified, res.verification.message
    assert res.shooting.measuring_time_s >= res.shooting.start_measuring_time_s
    assert res.measuring_time_s > 1.5 * res.best_constant.measuring_time_s
    # the shape and its exported knots are the same function; the two runs differ only by the
    # integrator's step sequence (rtol 1e-6)
    assert res.measuring_time_s == pytest.approx(res.shooting.measuring_time_s, rel=1e-6)
    assert all(abs(r.measuring_time_s - res.measuring_time_s) <= 0.01 * res.measuring_time_s
               for r in res.verification.runs)


def test_unknown_method_and_options(problem_116):
    with pytest.raises(OptionError, match="--method 'newton'"):
        optimize_problem(problem_116, method="newton")
    with pytest.raises(OptionError, match="unknown option"):
        optimize_problem(problem_116, method="shooting", options={"max_simulations": 10, "bogus": 1})


def test_cli_optimize_shooting_profiles_reproduce(tmp_path):
    """Both exported profiles give the verified measuring time through `fcopt simulate`."""
    out = tmp_path / "opt"
    res = CliRunner().invoke(app, ["optimize", P116, "--method", "shooting", "--shooting-budget", "25",
                                   "--out", str(out), "-q"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    for key in ("measuring_time_s", "baseline_measuring_time_s", "best_constant_voltage_v",
                "best_constant_measuring_time_s", "kinematic_bound_s", "verified", "max_abs_dp_window_pa"):
        assert key in summary
    assert summary["verified"] is True
    for name in ("profile_time.csv", "profile_position.csv"):
        sim_out = tmp_path / name.replace(".csv", "")
        r = CliRunner().invoke(app, ["simulate", P116, "--voltage", str(out / name), "--out", str(sim_out), "-q"])
        assert r.exit_code == 0, r.output
        t = json.loads((sim_out / "summary.json").read_text())["measuring_time_s"]
        assert t == pytest.approx(summary["measuring_time_s"], rel=5e-3)
    assert read_voltage_profile(out / "profile_position.csv").by == "position"


def _assert_valid_window(res, problem):
    """The verified window is one a calibration can use: every [limits] condition holds, the
    check valve passes no gas backwards, and the motor stays inside its law's range."""
    w = res.simulation.window
    lim = problem.limits
    assert abs(w.leak_fraction_window) <= lim.max_leak_fraction
    assert w.meter_flow_swing_window <= lim.meter_flow_tolerance
    assert w.max_valve_flow_fraction_window <= lim.max_valve_flow_fraction
    tr = res.simulation.trajectory
    assert np.all(tr["valve_kg_per_s"] >= 0.0)
    motor = problem.motor
    u = tr["u_v"]
    assert u.min() >= motor.law_min_voltage_v - 1e-6 and u.max() <= motor.law_max_voltage_v + 1e-6
    # the slip constraint holds at the collocation nodes; between them (and on the finer grid)
    # a slip of -0.5 % is tolerated (the motor's braking force there is below 1 N)
    assert tr["motor_slip"].min() >= motor.law_min_slip - 5e-3
    assert np.all(np.abs(tr["motor_force_n"]) <= motor.max_force_n + 1e-6)


def test_collocation_meets_targets(collocation_116, problem_116):
    """Targets on prototype-116 under the valid window: >= 95 % of the kinematic bound, >= 1.8x
    the best constant voltage (judged by the same definition), verified by simulation on the
    problem grid and a finer grid, every condition of the window kept."""
    res = collocation_116
    assert res.verified, res.verification.message
    assert res.solver["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert res.measuring_time_s >= 0.95 * res.bound.bound_s
    assert res.measuring_time_s >= 1.8 * res.best_constant.measuring_time_s
    _assert_valid_window(res, problem_116)
    # the band holds in the verified simulation, and between the collocation nodes
    assert res.simulation.window.max_abs_dp_pa <= problem_116.limits.dp_max_pa
    assert res.solver["max_abs_dp_between_nodes_pa"] <= problem_116.limits.dp_max_pa + 0.5
    # the optimiser's prediction and the simulation agree within the 1 %
    assert abs(res.solver["predicted_measuring_time_s"] - res.measuring_time_s) <= 0.01 * res.measuring_time_s
    # the profile respects the inverter: range and slew limit
    prof = res.profile_time
    u, t = np.array(prof.voltages_v), np.array(prof.knots)
    inv = problem_116.inverter
    assert u.min() >= inv.min_voltage_v - 1e-6 and u.max() <= inv.max_voltage_v + 1e-6
    assert np.max(np.abs(np.diff(u) / np.diff(t))) <= inv.slew_rate_v_per_s * (1 + 1e-6)


def _objective(res) -> float:
    """The collocation objective, -T + dp_weight x the integral of (dp/dp_max)^2 over the window,
    evaluated on a verified simulation (trapezoid on its output samples), with the window judged
    as the collocation problem judges it: the check valve counts as shut once its plate is closed
    far enough that even at dp_max it would pass less than the window allows (a sufficient
    condition; see design/collocation.py)."""
    from fcopt.design.collocation import CollocationSettings
    from fcopt.simulate import WindowCriteria, measuring_window

    tr, prob = res.simulation.trajectory, res.problem
    valve = prob.check_valve
    from fcopt.plant import build_plant

    plant = build_plant(prob)
    rho = plant.nominal_mass_flow_kg_per_s / (prob.flow.flow_m3_per_h / 3600.0)
    series = dict(tr.outputs)
    series["valve_kg_per_s"] = (np.maximum(tr["valve_open"], 0.0) * valve.area_m2
                                * np.sqrt(2.0 * rho * prob.limits.dp_max_pa / valve.zeta))
    w = measuring_window(series, WindowCriteria.from_problem(prob, plant.nominal_mass_flow_kg_per_s))
    t = tr.t_s
    inside = (t >= w.start_s) & (t <= w.end_s)
    q = (tr["dp_pa"][inside] / res.problem.limits.dp_max_pa) ** 2
    return -w.duration_s + CollocationSettings().dp_weight_s * float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(t[inside])))


def test_collocation_not_below_shooting(collocation_116, problem_116):
    """Collocation is never worse than the shape search (here a 60-simulation search), judged by
    the objective both are after: the measuring time, less the small weight on dp^2 that makes
    collocation prefer dp near 0 (1e-3 s: the verified figures are simulations at rtol 1e-6)."""
    shoot = optimize_problem(problem_116, method="shooting", options={"max_simulations": 60})
    assert _objective(collocation_116) <= _objective(shoot) + 1e-3
    assert collocation_116.simulation.window.rms_dp_window_pa < shoot.simulation.window.rms_dp_window_pa


def test_collocation_options_are_checked(problem_116):
    for opts, msg in (({"linear_solver": "pardiso"}, "pardiso"), ({"linear_solver": "ma57"}, "HSL"),
                      ({"bogus": 1}, "unknown option")):
        with pytest.raises(OptionError, match=msg):
            optimize_problem(problem_116, method="collocation", options=opts)


def test_infeasible_request_is_diagnosed(tmp_path):
    """A flow the motor cannot follow: exit 3, one line with the diagnosis, nothing written."""
    out = tmp_path / "never"
    res = CliRunner().invoke(app, ["optimize", P116, "--set", "flow.flow_m3_per_h=400", "--out", str(out)])
    assert res.exit_code == 3, res.output
    assert not res.stdout.strip()
    # progress lines ("fcopt optimize: ...", printed when stderr is not a terminal) precede the error
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("fcopt ")]
    assert len(lines) == 1 and "infeasible" in lines[0] and "gas velocity" in lines[0]
    assert not out.exists()


def test_collocation_profiles_reproduce_through_simulate(collocation_116, tmp_path):
    """Both exported profiles of the collocation optimum give its verified measuring time when
    fed to `fcopt simulate --voltage` (0.5 %: the position profile is thinned to 400 knots)."""
    collocation_116.write(tmp_path)
    for name in ("profile_time.csv", "profile_position.csv"):
        out = tmp_path / name.replace(".csv", "")
        r = CliRunner().invoke(app, ["simulate", P116, "--voltage", str(tmp_path / name), "--out", str(out), "-q"])
        assert r.exit_code == 0, r.output
        t = json.loads((out / "summary.json").read_text())["measuring_time_s"]
        assert t == pytest.approx(collocation_116.measuring_time_s, rel=5e-3)


@pytest.mark.parametrize("name", ["prototype-065", pytest.param("natural-gas-50bar", marks=pytest.mark.slow)])
def test_collocation_targets_other_problems(name):
    """065 m3/h: the same targets as 116; natural gas at 50 bar: converges, verifies, keeps the
    valid window."""
    from fcopt.problem import load_problem

    problem = load_problem(ROOT / "problems" / f"{name}.toml")
    res = optimize_problem(problem, method="collocation")
    assert res.verified, res.verification.message
    _assert_valid_window(res, problem)
    if name == "prototype-065":
        assert res.measuring_time_s >= 0.95 * res.bound.bound_s
        assert res.measuring_time_s >= 1.8 * res.best_constant.measuring_time_s


#: A measuring phase meshed far too coarsely (intervals of ~1 s): its optimum breaks the window
#: between the nodes, which the verify-refine loop must find and repair.
COARSE_MESH = {"measure_interval_s": 1.0, "intervals_measure_min": 8, "measure_start_intervals": 3,
               "margin_pa": 0.0, "dp_weight_s": 0.0}


def test_refinement_repairs_a_failed_verification(problem_116):
    """With a far too coarse mesh the first optimum breaks the window between nodes and in
    simulation; the verify-refine loop splits intervals, widens the margin and ends verified."""
    res = optimize_problem(problem_116, method="collocation", options={**COARSE_MESH, "max_refinements": 4})
    history = res.solver["history"]
    assert len(history) >= 2 and history[1]["reason"]          # the first solve failed verification
    assert res.verified, res.verification.message
    assert history[-1]["intervals"][2] > history[0]["intervals"][2]


def test_unverified_result_exits_3_and_keeps_results(tmp_path, monkeypatch):
    """A far too coarse mesh, no margin, no weight on dp and no refinement: reported as
    unverified, exit code 3, results written."""
    from dataclasses import replace

    from fcopt.design import collocation

    coarse = replace(collocation.CollocationSettings(), **COARSE_MESH)
    monkeypatch.setattr(collocation.CollocationSettings, "from_options",
                        classmethod(lambda cls, options: replace(coarse, **(options or {}))))
    out = tmp_path / "unverified"
    res = CliRunner().invoke(app, ["optimize", P116, "--margin-pa", "0", "--max-refinements", "0",
                                   "--out", str(out), "-q"])
    assert res.exit_code == 3, res.output
    assert "not verified" in res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verified"] is False and summary["verification_message"]
