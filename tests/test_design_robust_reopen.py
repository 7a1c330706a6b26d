"""The robust design where the start-ups reopen the check valve (natural gas at 20 bar with the
50-bar rig): a clear outcome where the scenario set cannot be made, and the multi-scenario
problem with one phase per valve event against the nominal problem with reopenings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fcopt.design.collocation import IPOPT_OPTIONS, CollocationSettings, MeasuringTimeOCP
from fcopt.design.robust import MultiScenarioOCP, choose_scenarios, stacked_guess
from fcopt.design.runs import RigSimulations
from fcopt.design.session import start_from_result, start_up_reopenings
from fcopt.errors import InfeasibleError, OptionError
from fcopt.plant import steady_initial_state
from fcopt.simulate import ConstantVoltage

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
#: The best constant voltage of this point on the optimisation grid: every start-up reopens the
#: valve (tests/test_design_session.py).
U_START_V = 1.537


def test_a_scenario_without_a_steady_start_is_named_by_the_screening(ng_20bar):
    """close_dp at +2u (60 + 2 x 10 Pa) lies above the held piston's dp (65 Pa): that rig has
    no steady start (the valve would chatter at rest). The screening says which rig and what
    to lower, as one InfeasibleError (exit code 3), instead of the initial state's bare message
    about a close_dp the problem file does not have."""
    key = "check_valve.close_dp_pa"
    with pytest.raises(InfeasibleError, match=r"screening: the rig at \+2u check_valve.close_dp_pa "
                                              r"\(check_valve.close_dp_pa = 80\).*lower --spread") as err:
        choose_scenarios(ng_20bar, 2, ConstantVoltage(U_START_V), spread=2.0, keys=[key])
    assert "\n" not in str(err.value)
    # at 0.4u (64 Pa) the rig starts: the screening ranks it
    ok = choose_scenarios(ng_20bar, 2, ConstantVoltage(U_START_V), spread=0.4, keys=[key])
    assert [r["key"] for r in ok.screening] == [key]


def test_the_events_of_every_valve_become_phases_in_the_order_they_happen(ng_20bar, ng_20bar_runs):
    """A rig whose valve reseats 3 Pa higher: each scenario's start-up reopens its valve k_i
    times, the guess has sum(2 k_i + 1) valve events and the phases follow them in time; each
    valve's thresholds alternate (close_dp, open_dp, close_dp, ...), a count the run does not
    show gives no guess, and an order in which a valve does not end closed is refused."""
    sched = ConstantVoltage(U_START_V)
    rig = ng_20bar.replace(**{"check_valve.close_dp_pa": 63.0})
    s = CollocationSettings()
    both = [ng_20bar_runs, RigSimulations(rig, cells_per_volume=s.cells_per_volume, cells_pipe=s.cells_pipe)]
    counts = [start_up_reopenings(r.run(sched)) for r in both]
    assert all(k is not None and k >= 1 for k in counts)
    assert stacked_guess(both, sched, reopenings=[counts[0] + 1, counts[1]]) is None
    g = stacked_guess(both, sched, reopenings=counts)
    assert g is not None
    flat = [i for grp in g.order for i in grp]
    assert sorted(flat) == [0] * (2 * counts[0] + 1) + [1] * (2 * counts[1] + 1)
    multi = MultiScenarioOCP([ng_20bar, rig], s, g.order, plants=[r.plant for r in both])
    assert multi.reopenings == tuple(counts)
    assert len(multi.ocp.phases) == len(g.order) + 2
    assert all(d >= 0 for d in g.guess.durations)
    for i in (0, 1):
        names = [b.name for b in multi.ocp.boundary if b.name.startswith("valve") and b.name.endswith(f"{i}]")]
        # a valve that switches with another one (within CLOSING_TIE_S) has no row of its own
        mine = [j for j, grp in enumerate(g.order) if i in grp]
        led = [n for n, j in enumerate(mine) if g.order[j][0] == i]
        assert len(names) == len(led)
        assert all(name.startswith("valve reopens" if n % 2 else "valve closes") for name, n in
                   zip(names, led, strict=True))
    with pytest.raises(OptionError, match="odd number"):
        MultiScenarioOCP([ng_20bar, rig], s, [(0,), (1,), (0,)], plants=[r.plant for r in both])


def test_one_scenario_with_reopenings_is_the_nominal_problem_with_reopenings(ng_20bar, ng_20bar_runs):
    """K = 1 on a start-up with k reopenings: the same NLP as MeasuringTimeOCP(reopenings=k)
    (same size), and from the same guess IPOPT takes the same steps. Compared after 15
    iterations (the full solve takes a minute on this point; the slow test below solves it):
    identical NLPs give the same iterate to rounding (1e-9 relative), a difference in any row or
    scaling would move it by far more."""
    settings = CollocationSettings()
    sched = ConstantVoltage(U_START_V)
    res = ng_20bar_runs.run(sched)
    k = start_up_reopenings(res)
    opts = IPOPT_OPTIONS | {"max_iter": 15}
    nominal = MeasuringTimeOCP(ng_20bar, settings, plant=ng_20bar_runs.plant, reopenings=k, ipopt_options=opts)
    guess, _ = start_from_result(ng_20bar_runs, res, k)
    x0 = steady_initial_state(nominal.plant, nominal.p, s0_m=ng_20bar.cylinder.start_position_m).x
    g = stacked_guess([ng_20bar_runs], sched, reopenings=k)
    assert g is not None and g.order == ((0,),) * (2 * k + 1)
    multi = MultiScenarioOCP([ng_20bar], settings, g.order, plants=[ng_20bar_runs.plant], ipopt_options=opts)
    assert [ph.n_intervals for ph in multi.ocp.phases] == [ph.n_intervals for ph in nominal.ocp.phases]
    assert (multi.nlp.n_variables, multi.nlp.n_constraints) == (nominal.nlp.n_variables, nominal.nlp.n_constraints)
    sol_n, sol_m = nominal.solve(x0, guess), multi.solve(g.guess)
    assert sol_n.stats.iterations == sol_m.stats.iterations == 15
    np.testing.assert_allclose(np.asarray(sol_m.durations, dtype=float), np.asarray(sol_n.durations, dtype=float),
                               rtol=1e-9)
    np.testing.assert_allclose(multi.profile(sol_m).voltages_v, nominal.profile(sol_n).voltages_v, atol=1e-9)


@pytest.mark.slow
def test_one_scenario_with_reopenings_ends_where_the_nominal_problem_ends(ng_20bar, ng_20bar_runs):
    """The full solve of both (about a minute each) from the start the nominal problem chooses
    (the best candidate shape): the same end, status and iterations, and the same measuring
    time to 1e-6 relative, as for the three-phase problem (tests/test_design_robust.py). From
    the shapes around 1.537 V the NLP ends in Restoration_Failed near T = 7.05 s (from those
    around the session's 1.53724 V it converges: docs/robust.md, Limits); measured, not
    asserted, since the point is that both NLPs end at the same iterate."""
    from fcopt.design.session import candidate_guesses, choose_start

    settings = CollocationSettings()
    guess, _, sched, k = choose_start(ng_20bar_runs, candidate_guesses(ng_20bar_runs, U_START_V))
    assert k >= 1
    nominal = MeasuringTimeOCP(ng_20bar, settings, plant=ng_20bar_runs.plant, reopenings=k)
    x0 = steady_initial_state(nominal.plant, nominal.p, s0_m=ng_20bar.cylinder.start_position_m).x
    sol_n = nominal.solve(x0, guess)
    g = stacked_guess([ng_20bar_runs], sched, reopenings=k)
    multi = MultiScenarioOCP([ng_20bar], settings, g.order, plants=[ng_20bar_runs.plant], ipopt_options=IPOPT_OPTIONS)
    sol_m = multi.solve(g.guess)
    assert (sol_m.stats.status, sol_m.stats.iterations) == (sol_n.stats.status, sol_n.stats.iterations)
    assert float(sol_m.durations[-1]) == pytest.approx(float(sol_n.durations[-1]), rel=1e-6)
    assert float(sol_n.durations[-1]) > 5.0          # a long window, not a collapsed one


@pytest.mark.slow
def test_a_robust_profile_is_verified_where_the_valves_reopen(ng_20bar):
    """K = 2 at 0.4 u of the rolling coefficient (the top key of the screening here), from the
    nominal optimum, whose start-up reopens the nominal rig's valve 3 times and the other's 4:
    the multi-scenario problem follows each valve's own count, and the profile is verified by
    simulation on both rigs (1 %: the verification's tolerance) at a common window within 5 %
    of the nominal optimum's (robustness at 0.4 u costs about 1 % here: docs/robust.md)."""
    from fcopt.design.optimize import optimize_problem
    from fcopt.design.robust import robust_optimum

    nominal = optimize_problem(ng_20bar)
    assert nominal.verification.verified
    sset = choose_scenarios(ng_20bar, 2, nominal.profile_time, spread=0.4, keys=["piston.rolling_coefficient"])
    r = robust_optimum(ng_20bar, sset, reference_profiles=[nominal.profile_time])
    assert r.verified, r.message
    assert min(r.solver["valve_reopenings"]) >= 1
    assert sum(len(g) for g in r.order) == sum(2 * n + 1 for n in r.solver["valve_reopenings"])
    assert r.min_scenario_measuring_time_s >= 0.99 * r.predicted_measuring_time_s
    assert r.predicted_measuring_time_s >= 0.95 * nominal.measuring_time_s
