"""The multi-scenario problem (design/robust.py) against the nominal one, and the scenario set."""

from __future__ import annotations

import numpy as np
import pytest

from fcopt.design.collocation import IPOPT_OPTIONS, CollocationSettings, MeasuringTimeOCP
from fcopt.design.session import guess_from_schedule
from fcopt.design.robust import (MultiScenarioOCP, Scenario, ScenarioSet, choose_scenarios, scaled_scenarios,
                                 stacked_guess)
from fcopt.design.runs import RigSimulations
from fcopt.errors import OptionError
from fcopt.plant import steady_initial_state
from fcopt.simulate import ConstantVoltage, SimulationOptions

#: Best constant voltage of prototype-116 on the optimisation grid (docs/optimize.md): a start
#: inside the band, so both problems start from the same feasible guess.
U_START_V = 1.936


@pytest.fixture(scope="module")
def coarse_runs(problem_116):
    s = CollocationSettings()
    return RigSimulations(problem_116, cells_per_volume=s.cells_per_volume, cells_pipe=s.cells_pipe,
                   options=SimulationOptions.from_problem(problem_116))


def test_one_scenario_is_the_nominal_problem(problem_116, coarse_runs):
    """K = 1: the same NLP as the nominal problem (same size), solved from the same guess to the
    same measuring time. Tolerance 1e-6 relative: the two NLPs differ only in names, so IPOPT
    takes the same steps; any difference in the formulation would move T by far more."""
    settings = CollocationSettings()
    sched = ConstantVoltage(U_START_V)
    nominal = MeasuringTimeOCP(problem_116, settings, plant=coarse_runs.plant)
    guess, _ = guess_from_schedule(coarse_runs, sched)
    x0 = steady_initial_state(nominal.plant, nominal.p, s0_m=problem_116.cylinder.start_position_m).x
    sol_n = nominal.solve(x0, guess)
    g = stacked_guess([coarse_runs], sched)
    assert g is not None and g.order == ((0,),)
    multi = MultiScenarioOCP([problem_116], settings, g.order, plants=[coarse_runs.plant], ipopt_options=IPOPT_OPTIONS)
    assert (multi.nlp.n_variables, multi.nlp.n_constraints) == (nominal.nlp.n_variables, nominal.nlp.n_constraints)
    sol_m = multi.solve(g.guess)
    assert sol_n.stats.success and sol_m.stats.success
    t_n, t_m = float(sol_n.durations[2]), float(sol_m.durations[-1])
    assert t_m == pytest.approx(t_n, rel=1e-6)
    # and the same profile
    p_n, p_m = nominal.profile(sol_n), multi.profile(sol_m)
    np.testing.assert_allclose(p_m.voltages_v, p_n.voltages_v, atol=1e-6)


def test_each_valve_closes_on_its_own_unless_they_close_together(problem_116, coarse_runs):
    """A rig whose valve reseats 10 Pa later closes in its own phase (one closing row each);
    a rig with a 1 % slower synchronous velocity closes within 2 ms of the nominal one (while
    the valve is open the piston hardly moves): one closing row, the other valve follows it."""
    s = CollocationSettings()
    sched = ConstantVoltage(U_START_V)

    def build(rig):
        runs = [coarse_runs, RigSimulations(rig, cells_per_volume=s.cells_per_volume, cells_pipe=s.cells_pipe)]
        g = stacked_guess(runs, sched)
        assert g is not None
        return g, MultiScenarioOCP([problem_116, rig], s, g.order, plants=[r.plant for r in runs])

    late = problem_116.replace(**{"check_valve.close_dp_pa": 70.0})
    g, multi = build(late)
    assert g.order == ((1,), (0,))        # the valve with the higher reseat pressure closes first
    assert [ph.name for ph in multi.ocp.phases] == ["release", "release 1", "accelerate", "measure"]
    names = [b.name for b in multi.ocp.boundary]
    assert sum(n.startswith("valve closes") for n in names) == 2
    assert any(n.startswith("leak budget") and n.endswith("[scenario 1]") for n in names)

    slow = problem_116.replace(**{"motor.sync_velocity_m_per_s_v": 0.99 * problem_116.motor.sync_velocity_m_per_s_v})
    g, multi = build(slow)
    assert len(g.order) == 1 and sorted(g.order[0]) == [0, 1]
    assert [ph.name for ph in multi.ocp.phases] == ["release", "accelerate", "measure"]
    assert sum(b.name.startswith("valve closes") for b in multi.ocp.boundary) == 1


def test_scenario_set_shape(problem_116):
    """K = 6: the nominal rig, both sides of the two top-ranked keys and their worst corner at
    distance spread; K = 4: one pair and the second key's worse side; spreads are validated."""
    ref = ConstantVoltage(U_START_V)
    six = choose_scenarios(problem_116, 6, ref, spread=1.0)
    names = [s.name for s in six.scenarios]
    top = [r["key"] for r in six.screening[:2]]
    assert names[:5] == ["nominal"] + [f"{sign}1u {k}" for k in top for sign in "-+"]
    # ranked by the largest |dp| over the reference's window, worst first
    dps = [r["max_abs_dp_pa"] for r in six.screening]
    assert dps == sorted(dps, reverse=True)
    corner = six.scenarios[-1]
    assert names[-1] == "worst corner" and np.linalg.norm(corner.z) == pytest.approx(1.0)
    assert np.count_nonzero(corner.z) == 2
    four = choose_scenarios(problem_116, 4, ref, spread=1.0)
    second = four.screening[1]
    assert [s.name for s in four.scenarios][-1] == f"{'+' if second['worse_sign'] > 0 else '-'}1u {second['key']}"
    assert len({s.name for s in four.scenarios}) == 4
    with pytest.raises(OptionError, match="spread"):
        choose_scenarios(problem_116, 3, ref, spread=0.0)


def test_scaled_scenarios_move_along_the_same_direction(problem_116):
    s = Scenario("+1u v_S", (1.0,) + (0.0,) * 16, {}, "")
    key = "motor.sync_velocity_m_per_s_v"
    u = problem_116.uncertainty.standard_uncertainties(problem_116, [key])[key]
    nominal = Scenario("nominal", (0.0,) * 17, {}, "")
    out = scaled_scenarios(problem_116, ScenarioSet((nominal, s), 1.0, (), "", 0.0), 2.0)
    assert out[0] is problem_116
    assert out[1].motor.sync_velocity_m_per_s_v == pytest.approx(problem_116.motor.sync_velocity_m_per_s_v + 2 * u)


def test_blended_profile_runs_from_the_constant_to_the_reference():
    """Share 0 is the constant voltage, 1 the reference, 0.5 the mean of both at every knot."""
    from fcopt.design.robust import blended_profile
    from fcopt.simulate import VoltageProfile

    ref = VoltageProfile(by="time", knots=(0.0, 0.5, 2.0), voltages_v=(1.0, 3.0, 2.5), source="nominal optimum")
    assert blended_profile(ref, 2.0, 0.0).voltages_v == pytest.approx((2.0, 2.0, 2.0))
    assert blended_profile(ref, 2.0, 1.0).voltages_v == pytest.approx(ref.voltages_v)
    half = blended_profile(ref, 2.0, 0.5)
    assert half.knots == ref.knots and half.by == "time"
    assert half.voltages_v == pytest.approx((1.5, 2.5, 2.25))
    assert "nominal optimum" in half.describe()


def test_a_solve_that_stops_short_goes_on_with_its_best_feasible_iterate_and_simulation_decides(problem_116):
    """IPOPT held short of convergence (tolerance 1e-14 and no 'acceptable' stop: it stops at
    its 70 iterations) ends at a feasible iterate with a longer window than the start: that
    iterate is kept, said to be one, and verified by simulation like an optimum (its simulated
    window within the 1 % of the check). After 3 iterations no iterate is feasible yet: the
    solve fails with IPOPT's status, as before."""
    from fcopt.design.robust import robust_optimum
    from fcopt.errors import InfeasibleError

    scen = choose_scenarios(problem_116, 1, ConstantVoltage(U_START_V))
    r = robust_optimum(problem_116, scen, ipopt_options={"max_iter": 70, "tol": 1e-14, "acceptable_iter": 0})
    kept = r.solver["accepted_iterate"]
    assert r.solver["status"] == "Maximum_Iterations_Exceeded" and kept is not None
    assert kept["ipopt_status"] == "Maximum_Iterations_Exceeded" and kept["max_violation"] <= 1e-6
    assert kept["predicted_measuring_time_s"] > r.solver["guess_common_measuring_time_s"]
    assert r.verified and r.checks[0].measuring_time_by_time_s == pytest.approx(r.predicted_measuring_time_s, rel=0.01)
    with pytest.raises(InfeasibleError, match="did not converge"):
        robust_optimum(problem_116, scen, ipopt_options={"max_iter": 3})
